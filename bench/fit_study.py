"""A `dipe fit` recipe over several seeds on one clip, in one command: the fits (some at a time, one thread
each), the raw sample's depth of each (bench/video_depth_raw.py), and one table of mean ± sd beside the
references, the form every fit table of docs/results.md takes.

    python bench/fit_study.py --out runs/study_default [--seeds 0,1,2,3] [--parallel 2] [-- FIT OPTIONS]
    python bench/fit_study.py --out runs/study_imagenet -- --model.pretrained imagenet    # online: the open lever

Without ``--clip`` the clip is the shared KITTI 07 sample, written once as OUT/kitti07/drive07.mp4 with its
poses (bench/video_from_kitti.py). Everything after ``--`` goes to every ``dipe fit`` as it is. Each seed's
fit goes to OUT/seedK (its log OUT/seedK.log); a seed whose ``fit.json`` is there is reused, so the command
continues after an interruption. The table goes to stdout, OUT/study.md and OUT/study.json:

- poses: snippet ATE over all the clip's snippets and over its held-out tail, from each fit's own table;
- the clip's held-out frames: depth AbsRel at points triangulated with the ground-truth poses, as ``dipe fit``
  scores them on the clip's own frames (bench/video_depth_tail.py scores the sample's PNG frames instead);
- the raw sample: depth AbsRel against its Velodyne (frames 21-39), skipped when the sample is absent;
- the references' rows: constant velocity and two-view geometry for the poses, one depth for every pixel and
  the row prior for depth. Compare a study only with one run on the same CPU kind (rounding moves a fit
  about as far as a seed does).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
sys.path.insert(0, str(BENCH))

from gpu_study import Job, run_jobs  # noqa: E402 - the bench's one runner of dipe children; it puts src/ on the path

from dipe.apps.pipeline.checks import parse_seeds  # noqa: E402

RAW_SAMPLE = ROOT.parent / "shared" / "data" / "kitti_raw_sample"
COLUMNS = ["all snippets", "held-out tail", "the clip's held-out frames", "raw sample", "training (min)"]


def _seeds(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--seeds: ")) from None


def _rows_by_name(fit: dict) -> dict[str, dict]:
    return {r["frames"].split(" (")[0]: r for r in fit.get("pose") or []}


def seed_row(fit: dict, raw: dict | None) -> dict[str, float | None]:
    """One seed's figures from its fit.json and its raw-sample metrics.json (None where there are none)."""
    rows = _rows_by_name(fit)
    held = ((fit.get("depth_held_out") or {}).get("results") or {}).get("fitted depth network")
    return {
        "all snippets": rows["all frames"]["network"][0] if "all frames" in rows else None,
        "held-out tail": rows["held-out tail"]["network"][0] if "held-out tail" in rows else None,
        "the clip's held-out frames": held["abs_rel"] if held else None,
        "raw sample": raw["abs_rel"] if raw else None,
        "training (min)": fit["train_wall_s"] / 60,
    }


def reference_row(fit: dict, raw: dict | None, constant: dict | None) -> dict[str, str]:
    """What a user would pick instead, in the same columns (the references do not depend on the seed)."""
    rows = _rows_by_name(fit)
    held = (fit.get("depth_held_out") or {}).get("results") or {}

    def pose(name: str) -> str:
        r = rows.get(name, {})
        return " / ".join(f"{r[k][0]:.4f}" for k in ("constant velocity", "two-view geometry") if k in r) if r else ""

    def depth(results: dict, row_prior: float | None) -> str:
        parts = [f"{results['abs_rel']:.3f}"] if results else []
        return " / ".join(parts + ([f"{row_prior:.3f}"] if row_prior is not None else []))

    return {
        "all snippets": pose("all frames"),
        "held-out tail": pose("held-out tail"),
        "the clip's held-out frames": depth(held.get("one depth for every pixel", {}),
                                            held.get("row prior (training frames' points)", {}).get("abs_rel")),
        "raw sample": depth(constant or {}, ((raw or {}).get("reference_row_mean") or {}).get("abs_rel")),
        "training (min)": "",
    }


def _cell(values: list[float | None], digits: int) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return ""
    if len(got) == 1:
        return f"{got[0]:.{digits}f}"
    return f"{statistics.mean(got):.{digits}f} ± {statistics.stdev(got):.{digits}f}"


def study_table(per_seed: dict[int, dict], references: dict[str, str]) -> str:
    digits = {"all snippets": 4, "held-out tail": 4, "the clip's held-out frames": 3, "raw sample": 3,
              "training (min)": 1}  # fmt: skip
    lines = ["| seed | " + " | ".join(COLUMNS) + " |", "| --- " * (len(COLUMNS) + 1) + "|"]
    for k, row in sorted(per_seed.items()):
        lines.append(f"| {k} | " + " | ".join(_cell([row[c]], digits[c]) for c in COLUMNS) + " |")
    lines.append(f"| **mean ± sd ({len(per_seed)} seeds)** | "
                 + " | ".join(_cell([r[c] for r in per_seed.values()], digits[c]) for c in COLUMNS) + " |")  # fmt: skip
    lines.append("| references: constant velocity / two-view geometry (poses); one depth for every pixel / row "
                 "prior (depth) | " + " | ".join(references[c] for c in COLUMNS) + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = "python bench/fit_study.py " + " ".join(argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3], help="comma-separated (default 0,1,2,3)")
    p.add_argument("--parallel", type=int, default=2, help="fits at once (default 2, for 2 cores)")
    p.add_argument("--threads", type=int, default=1, help="threads per fit (default 1)")
    p.add_argument("--clip", type=Path, help="the clip (default: the shared KITTI 07 sample as an mp4)")
    p.add_argument("--poses", type=Path, help="its ground-truth poses (KITTI format; default with the sample)")
    p.add_argument("--raw", type=Path, default=RAW_SAMPLE, help="the KITTI raw sample for the raw-sample column")
    args = p.parse_args(argv)
    if args.parallel < 1 or args.threads < 1:
        p.error("--parallel and --threads must be at least 1")
    if (args.clip is None) != (args.poses is None):
        p.error("give --clip and --poses together, or neither for the shared KITTI 07 sample")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.clip is None:
        folder = args.out / "kitti07"
        args.clip, args.poses = folder / "drive07.mp4", folder / "drive07_poses.txt"
        if not args.clip.is_file():
            code = subprocess.run([sys.executable, str(BENCH / "video_from_kitti.py"), "--out", str(folder)]).returncode
            if code != 0:
                return code
    for path in (args.clip, args.poses):
        if not path.is_file():
            p.error(f"not found: {path}")

    # The children run in the project's root: every path they get is absolute.
    out, clip, poses = args.out.resolve(), args.clip.resolve(), args.poses.resolve()
    jobs = [
        Job(f"seed{k}", ["fit", str(clip), "--poses", str(poses), "--out", str(out / f"seed{k}"), "--seed", str(k),
                         "--trainer.cpu_threads", str(args.threads), *extra])
        for k in args.seeds if not (out / f"seed{k}" / "fit.json").is_file()
    ]  # fmt: skip
    for k in args.seeds:
        if (out / f"seed{k}" / "fit.json").is_file():
            print(f"  seed {k}: reusing {out / f'seed{k}' / 'fit.json'}")
    run_jobs(jobs, args.parallel, out, args.threads)
    failed = [j.name for j in jobs if j.status != "done"]
    if failed:
        print(f"fit_study: {', '.join(failed)} failed; see their logs in {args.out}", file=sys.stderr)
        return 1

    per_seed, raw, constant = {}, None, None
    for k in args.seeds:
        fit = json.loads((args.out / f"seed{k}" / "fit.json").read_text())
        raw = None
        if args.raw.is_dir():
            scored = args.out / f"seed{k}" / "depth_raw"
            if not (scored / "metrics.json").is_file():
                ckpt = args.out / f"seed{k}" / "train" / "checkpoints" / "last.ckpt"
                code = subprocess.run([sys.executable, str(BENCH / "video_depth_raw.py"), "--checkpoint", str(ckpt),
                                       "--data", str(args.raw), "--out", str(scored)],
                                      stdout=subprocess.DEVNULL).returncode  # fmt: skip
                if code != 0:
                    print(f"fit_study: scoring seed {k} on the raw sample failed (its error is above)", file=sys.stderr)
                    return 1
            raw = json.loads((scored / "metrics.json").read_text())
            constant = json.loads((scored / "constant.json").read_text())
        per_seed[k] = seed_row(fit, raw)
    if not args.raw.is_dir():
        print(f"no raw sample at {args.raw}: the raw-sample column is left empty")
    table = study_table(per_seed, reference_row(fit, raw, constant))
    (args.out / "study.md").write_text(f"{command.strip()}\n\n{table}")
    (args.out / "study.json").write_text(json.dumps({"fit options": extra, "seeds": per_seed}, indent=1) + "\n")
    print(table, end="")
    print(f"wrote {args.out / 'study.md'} and study.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
