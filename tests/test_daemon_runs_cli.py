"""``tuner runs list/show`` read archives written by the journal."""

from __future__ import annotations

import argparse
import json

from tuner import runs_cli
from tuner.daemon.journal import Journal


def _run(argv):
    parser = argparse.ArgumentParser()
    runs_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_list_and_show(tmp_path, capsys):
    j = Journal.create(tmp_path, "20250101-000000-RCDS", {"algorithm": "RCDS", "pvs": ["A"], "initial": [1.0]})
    j.append("eval", index=1, beam_size=20.5, setpoints=[1.1])
    j.close()
    assert _run(["runs", "--data-dir", str(tmp_path), "list"]) == 0
    out = capsys.readouterr().out
    assert "20250101-000000-RCDS" in out and "UNFINISHED" in out and "20.500" in out
    assert _run(["runs", "--data-dir", str(tmp_path), "show", "20250101"]) == 0
    assert "write RESTORE" in capsys.readouterr().out
    assert _run(["runs", "--data-dir", str(tmp_path), "show", "nope"]) == 1
    assert "no run matching 'nope'" in capsys.readouterr().err


def test_data_dir_flag_wins_over_the_environment_and_json_is_the_raw_file(tmp_path, capsys, monkeypatch):
    j = Journal.create(tmp_path, "20250101-000000-RCDS", {"algorithm": "RCDS", "pvs": ["A"], "initial": [1.0]})
    j.append("eval", index=1, beam_size=20.5, setpoints=[1.1])
    j.append("event", message="paused")
    j.append("eval", index=2, beam_size=19.5, setpoints=[1.2])
    j.close()
    monkeypatch.setenv("TUNER_DATA_DIR", str(tmp_path / "elsewhere"))
    assert _run(["runs", "--data-dir", str(tmp_path), "show", "--json", "20250101"]) == 0
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    with open(next(tmp_path.glob("*.jsonl"))) as handle:
        assert printed == [json.loads(line) for line in handle]
    assert [r.get("index") for r in printed if "index" in r] == [1, 2]
