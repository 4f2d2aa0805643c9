"""multion's JSON file formats are read by one checked reader (``read_format_json``): a file that
cannot be read, is not JSON, or is another format is named with what is wrong."""

from __future__ import annotations

import json

import pytest

from multion.core.files import read_format_json
from multion.experiments.probe import PROBE_FORMAT, read_probe_file
from multion.experiments.records import RECORD_FORMAT, read_record


def test_a_file_of_the_format_is_read(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps({"format": "f-v1", "x": [1, 2]}))
    assert read_format_json(str(tmp_path / "r.json"), "f-v1", "thing") == {"format": "f-v1", "x": [1, 2]}


@pytest.mark.parametrize(
    "content, match",
    [
        (None, r"multion job record .*missing.json cannot be read: .*No such file"),
        ("{not json", r"multion job record .*r.json is not valid JSON: Expecting property name"),
        ("[1, 2]", r"r.json is not a multion job record \(expected format 'multion-record-v1'\)"),
        (json.dumps({"format": PROBE_FORMAT}), r"r.json is not a multion job record \(expected format"),
    ],
)
def test_a_record_that_is_not_one_is_named_with_what_is_wrong(tmp_path, content, match):
    path = tmp_path / ("missing.json" if content is None else "r.json")
    if content is not None:
        path.write_text(content)
    with pytest.raises(ValueError, match=match):
        read_record(str(path))


def test_a_probe_file_is_not_a_record_and_a_record_is_not_a_probe_file(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps({"format": RECORD_FORMAT}))
    with pytest.raises(ValueError, match=r"is not a multion probe file \(expected format 'multion-probe-v1'\)"):
        read_probe_file(str(tmp_path / "r.json"))


def test_json_that_python_cannot_read_is_named_with_its_file(tmp_path):
    """Nesting deeper than the parser's recursion, an integer of more than 4300 digits, bad syntax
    and bad bytes are a ValueError naming the file (not a RecursionError from the json module)."""
    from multion.core.files import load_json, parse_json

    cases = {
        "deep.json": ("[" * 200_000 + "]" * 200_000, "is refused: it nests lists or objects deeper"),
        "huge.json": ('{"n": ' + "7" * 5000 + "}", "is not valid JSON: Exceeds the limit"),
        "bad.json": ('{"a": 1,', "is not valid JSON: Expecting"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=f"record {tmp_path / name} {message}"):
            load_json(str(tmp_path / name), "record")
    (tmp_path / "latin1.json").write_bytes(b'{"a": "\xe9"}')
    with pytest.raises(ValueError, match="latin1.json is not UTF-8 text"):
        load_json(str(tmp_path / "latin1.json"))
    with pytest.raises(ValueError, match="missing.json cannot be read: No such file"):
        load_json(str(tmp_path / "missing.json"))
    assert parse_json('{"a": [1, 2]}', "x") == {"a": [1, 2]}
