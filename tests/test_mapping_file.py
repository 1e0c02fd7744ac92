"""dipe.mapping_file.read_mapping: the one reader of configs, model-folder configs and metrics files."""

from __future__ import annotations

import pytest

from dipe.mapping_file import read_mapping


def test_reads_yaml_and_json_mappings(tmp_path):
    (tmp_path / "a.yaml").write_text("data:\n  height: 96\nname: x\n")
    (tmp_path / "m.json").write_text('{"abs_rel": 0.12, "n": 3}')
    assert read_mapping(tmp_path / "a.yaml", "config file") == {"data": {"height": 96}, "name": "x"}
    assert read_mapping(tmp_path / "m.json", "metrics file") == {"abs_rel": 0.12, "n": 3}
    (tmp_path / "empty.yaml").write_text("")
    assert read_mapping(tmp_path / "empty.yaml", "config file", allow_empty=True) == {}
    # A YAML merge may be overridden by the mapping's own key: that is no key given twice.
    (tmp_path / "merge.yaml").write_text("base: &b {height: 96, width: 320}\ndata:\n  <<: *b\n  height: 128\n")
    assert read_mapping(tmp_path / "merge.yaml", "config file")["data"] == {"height": 128, "width": 320}


@pytest.mark.parametrize(
    ("name", "text", "error", "message"),
    [
        ("missing.yaml", None, FileNotFoundError, r"config file not found: .*missing\.yaml"),
        ("bad.yaml", "a: [1, 2\n", ValueError, r"bad\.yaml: not valid YAML: "),
        ("bad.json", '{"a": 1,', ValueError, r"bad\.json: not valid JSON: "),
        ("list.yaml", "- 1\n- 2\n", ValueError, r"list\.yaml: config file must be a mapping of keys, got list"),
        ("empty.yaml", "", ValueError, r"empty\.yaml: config file must be a mapping of keys, got NoneType"),
        ("python.yaml", "!!python/object/apply:os.system ['true']\n", ValueError, r"python\.yaml: not valid YAML"),
        # safe_load and json.loads keep the last of two equal keys without a word
        ("twice.yaml", "data:\n  height: 96\n  width: 320\n  height: 128\n", ValueError,
         r"twice\.yaml: not valid YAML: key 'height' given twice in one mapping.* line 4"),
        ("unhashable.yaml", "? [a, b]\n: 1\n", ValueError, r"unhashable\.yaml: not valid YAML: .*unhashable key"),
        ("twice.json", '{"abs_rel": 0.1, "abs_rel": 0.2}', ValueError,
         r"twice\.json: not valid JSON: key 'abs_rel' given twice"),
    ],
)
def test_bad_files_are_one_error_naming_the_file(tmp_path, name, text, error, message):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(error, match=message):
        read_mapping(path, "config file")
