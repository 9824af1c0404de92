"""``tuner knobs build|show|plot`` through the real CLI entry point."""

from __future__ import annotations

import argparse
import re

import numpy as np
import pytest

from ringmodel.ring import STATES as RING_STATES
from tuner.knobs import KnobSet
from tuner.knobs.cli import add_parser


def main(argv: list[str]) -> int:
    """Run ``tuner <argv>`` with only the knobs area registered, as tuner.cli does."""
    parser = argparse.ArgumentParser(prog="tuner")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


def test_show_and_plot_a_ring_knob_set(ring_knobs, tmp_path, capsys):
    path = ring_knobs.save(tmp_path / "k.npz")
    assert main(["knobs", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "seed 1, state uncorrected" in out
    ratio = re.search(r"beam-size Hessian \(BO's model prior\): largest off-diagonal / mean diagonal (\S+) over the "
                      r"first 8 knobs", out)
    assert ratio and 0.1 < float(ratio[1]) < 1.0, out  # the monitor sees more than the emittance
    rows = [line.split()[0] for line in out.splitlines() if line.strip().startswith("K")]
    assert rows == [f"K{i}" for i in range(1, 9)]
    assert main(["knobs", "plot", str(path), "--out", str(tmp_path / "fig")]) == 0
    for name in ("knobs_spectrum.png", "knobs_knob1_phase.png"):
        png = (tmp_path / "fig" / name).read_bytes()
        assert png.startswith(b"\x89PNG") and len(png) > 10_000


def test_show_says_when_a_set_has_no_beam_size_hessian(tmp_path, capsys):
    bare = KnobSet.identity(["A", "B"], [1e-5, 1e-5], units=["rad", "rad"])
    assert main(["knobs", "show", str(bare.save(tmp_path / "bare.npz"))]) == 0
    assert "beam-size Hessian: none (BO:PRIOR MODEL is refused" in capsys.readouterr().out


def test_show_refuses_a_non_knob_file(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    assert main(["knobs", "show", str(bad)]) == 2
    assert "no 'metadata' entry" in capsys.readouterr().err


def test_build_refuses_missing_output_directory(tmp_path, capsys):
    out = tmp_path / "absent" / "k.npz"
    assert main(["knobs", "build", "--seed", "1", "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err and not out.exists()


def test_build_writes_a_loadable_file(ring_knobs, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # without --out the file is named after the model, in the working directory
    assert main(["knobs", "build", "--seed", "1", "--state", "uncorrected"]) == 0
    out = tmp_path / "knobs_seed1_uncorrected.npz"
    assert capsys.readouterr().out.startswith("wrote knobs_seed1_uncorrected.npz: 81 knobs")
    ks = KnobSet.load(out, ring_knobs.corrector_names)
    assert ks.provenance["model_seed"] == 1 and ks.provenance["model_state"] == "uncorrected"
    assert ks.provenance["build_seconds"] > 0 and ks.kind == "eigen" and ks.count == 81
    assert np.all(np.diff(ks.spectrum) <= 0) and np.all(np.isfinite(ks.phases))
    # the same model gives the same knobs (signs included)
    stiff = ring_knobs.vectors[:, :8]
    np.testing.assert_allclose(ks.vectors[:, :8], stiff, rtol=0, atol=1e-9 * np.abs(stiff).max())


def test_build_rejects_an_unknown_state(tmp_path, capsys):
    out = tmp_path / "x.npz"
    with pytest.raises(SystemExit) as exc:
        main(["knobs", "build", "--seed", "1", "--state", "sideways", "--out", str(out)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --state: invalid choice: 'sideways'" in err and not out.exists()
    offered = set(re.findall(r"\w+", err.split("choose from")[1]))
    assert offered == set(RING_STATES)  # every state the model ring has, and only those
