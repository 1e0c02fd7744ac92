"""The report package: document rendering, link checking, figures, and a headless-browser render."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from dipe.report import Figure, Report, Section, Table, broken_links, local_references, write_report
from dipe.report.browser import find_chromium, screenshot
from dipe.report.document import format_cell, table_markdown
from dipe.report.figures import (
    GridRow,
    error_histograms,
    metric_bars,
    picture_grid,
    read_metrics_jsonl,
    training_curves,
)


def _png(path, size=(8, 6)):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, (200, 10, 10)).save(path)
    return path


def _report(fig="figures/a.png") -> Report:
    table = Table(["name", "AbsRel"], [["ours <b>", 0.12345], ["ref", float("nan")]], emphasis=(0,))
    return Report("T & title", "lead with `code` and **bold**", [
        Section("First", ["text 1 < 2", table]),
        Section("Second", [Figure(fig, "a caption")]),
        Section("Third", ["more"]),
    ])


def test_format_cell():
    assert format_cell(0.12345) == "0.123"
    assert format_cell(float("nan")) == "n/a"
    assert format_cell(None) == "n/a"
    assert format_cell(7) == "7"
    assert format_cell(1.0, digits=1) == "1.0"


def test_table_rows_must_match_header():
    with pytest.raises(ValueError, match="row 1 has 1 cells for 2 columns"):
        Table(["a", "b"], [[1, 2], [3]])


def test_figure_paths_stay_inside_the_report_folder():
    with pytest.raises(ValueError, match="relative"):
        Figure("/etc/passwd", "x")
    with pytest.raises(ValueError, match="relative"):
        Figure("../outside.png", "x")


def test_markdown_and_html_say_the_same_thing(tmp_path):
    r = _report()
    md = r.markdown()
    assert md.startswith("# T & title")
    assert "| **ours <b>** | **0.123** |" in md
    assert "| ref | n/a |" in md
    assert "![a caption](figures/a.png)" in md
    page = r.html()
    assert "<title>T &amp; title</title>" in page
    assert "ours &lt;b&gt;" in page and "<b>" not in page.replace("<body>", "")  # text is escaped
    assert "<code>code</code>" in page and "<strong>bold</strong>" in page
    assert 'href="#first"' in page and 'id="first"' in page  # table of contents with > 2 sections
    assert "http" not in page  # no external CSS, JS or fonts
    assert table_markdown(r.sections[0].blocks[1]).count("\n") == 4


def test_write_report_refuses_a_missing_figure_and_writes_nothing(tmp_path):
    with pytest.raises(FileNotFoundError, match="a.png"):
        write_report(_report(), tmp_path)
    assert list(tmp_path.iterdir()) == []
    _png(tmp_path / "figures" / "a.png")
    md, html = write_report(_report(), tmp_path)
    assert md.read_text().startswith("# T")
    assert broken_links(html) == []
    assert local_references(html) == ["figures/a.png", "figures/a.png"]  # the <a href> and the <img src>
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_broken_links_finds_missing_files_external_urls_and_escapes(tmp_path):
    _png(tmp_path / "ok.png")
    (tmp_path / "p.html").write_text(
        '<a href="#top">x</a><img src="ok.png"><img src="missing.png"><a href="https://example.com/x">e</a>'
        '<img src="data:image/png;base64,AAAA"><a href="../p.html">up</a><img src="ok%20two.png">'
    )
    assert broken_links(tmp_path / "p.html") == ["https://example.com/x", "missing.png", "../p.html", "ok two.png"]


def test_picture_grid_has_one_row_per_frame(tmp_path):
    rng = np.random.default_rng(0)
    H, W = 24, 64
    gt = np.linspace(5, 50, H)[:, None].repeat(W, 1)
    gt[:3] = 0  # sky
    car = np.zeros((H, W), bool)
    car[10:16, 20:30] = True
    row = GridRow("test/000/000010", rng.random((H, W, 3)), gt, gt * 1.1, rng.random((H, W)) > 0.3,
                  rng.random((H, W)) > 0.5, car, note="note")
    off = GridRow("b", rng.random((H, W, 3)), gt, gt, None, np.ones((H, W), bool))
    one = Image.open(picture_grid([row], tmp_path / "one.png"))
    two = Image.open(picture_grid([row, off], tmp_path / "two.png"))
    assert two.size[1] > 1.6 * one.size[1]  # a second row of pictures
    assert one.size[0] > 3 * one.size[1]  # five panels side by side
    with pytest.raises(ValueError, match="at least one row"):
        picture_grid([], tmp_path / "none.png")


def test_error_histograms_from_a_run_file(tmp_path):
    edges = np.linspace(0, 0.5, 11).tolist()
    history = [{"step": s, "counts": list(range(10)), "kept": list(range(10)), "mean": 0.1, "std": 0.05}
               for s in (0, 10, 20, 30, 40, 50, 60, 70)]
    (tmp_path / "h.json").write_text(json.dumps({"edges": edges, "history": history}))
    assert Image.open(error_histograms(tmp_path / "h.json", tmp_path / "h.png")).size[0] > 500
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        error_histograms(tmp_path / "bad.json", tmp_path / "x.png")
    (tmp_path / "empty.json").write_text(json.dumps({"edges": edges, "history": []}))
    with pytest.raises(ValueError, match="no histogram"):
        error_histograms(tmp_path / "empty.json", tmp_path / "x.png")


def test_training_curves_survive_a_torn_last_line(tmp_path):
    rows = [{"step": s, "epoch": 0, "loss": 1.0 / (s + 1), "mask_final/scale0": 0.5} for s in range(0, 50, 10)]
    rows.append({"step": 40, "epoch": 0, "val/abs_rel": 0.3})
    text = "\n".join(json.dumps(r) for r in rows) + '\n{"step": 50, "lo'
    (tmp_path / "metrics.jsonl").write_text(text)
    assert len(read_metrics_jsonl(tmp_path / "metrics.jsonl")) == 6
    assert training_curves(tmp_path / "metrics.jsonl", tmp_path / "c.png").is_file()
    (tmp_path / "val_only.jsonl").write_text(json.dumps(rows[-1]) + "\n")
    with pytest.raises(ValueError, match="no training rows"):
        training_curves(tmp_path / "val_only.jsonl", tmp_path / "c2.png")
    with pytest.raises(FileNotFoundError, match="nothing.jsonl"):
        read_metrics_jsonl(tmp_path / "nothing.jsonl")


def test_metric_bars(tmp_path):
    assert metric_bars(["a", "b"], [0.2, 0.3], [0.01, 0.02], tmp_path / "b.png", "AbsRel", 0.4, "ref").is_file()


@pytest.mark.skipif(find_chromium() is None, reason="chromium not installed")
def test_report_renders_in_headless_chromium(tmp_path):
    _png(tmp_path / "figures" / "a.png", (300, 120))
    _, html = write_report(_report(), tmp_path)
    shot = Image.open(screenshot(html, tmp_path / "shot.png", width=800, height=900)).convert("RGB")
    assert shot.size == (800, 900)
    pixels = np.asarray(shot).reshape(-1, 3)
    assert pixels.std() > 10  # text and table drawn, not a blank page
    red = (pixels[:, 0] > 150) & (pixels[:, 1] < 60) & (pixels[:, 2] < 60)
    assert red.sum() > 0.5 * 300 * 120  # the figure (a red 300x120 image) is drawn on the page
