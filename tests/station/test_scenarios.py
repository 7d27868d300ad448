"""Scenario resolution in the shell (groundstation.scenarios): the station's scenario
directory, inline points, and refusals that never echo file contents or paths."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.references import MAX_FILE_BYTES, Scenario
from groundstation.scenarios import (
    MAX_INLINE_POINTS,
    ScenarioError,
    ScenarioLibrary,
    scenario_points,
)
from mambo.errors import ConfigError


def _lib(tmp_path):
    d = tmp_path / "scenarios"
    d.mkdir()
    (d / "square.csv").write_text("t,x,y\n0,0,0\n4,0.5,0\n8,0.5,0.5\n")
    (d / "broken.toml").write_text('kind = "step"\nsecret = "hunter2"\n')
    return ScenarioLibrary(d)


def test_names_paper_dir_files_and_inline(tmp_path):
    lib = _lib(tmp_path)
    assert lib.names() == ["paper", "broken", "square"]
    assert lib.resolve({}, "paper", 1.0).name == "paper"
    sq = lib.resolve({"name": "square"}, "paper", 1.2)
    assert sq.points[-1] == (8.0, 0.5, 0.5, 1.2)
    inline = lib.resolve(scenario_points(sq), "paper", 1.0)
    assert inline.points == sq.points and inline.name == "square"


@pytest.mark.parametrize("args, message", [
    ({"name": "../../etc/passwd"}, "scenario name must be a plain name"),
    ({"name": "/etc/hostname"}, "scenario name must be a plain name"),
    ({"name": "nothere"}, "unknown scenario 'nothere' (this station has: paper, broken, square)"),
    ({"name": 3}, "scenario name must be a string"),
    ({"points": [0, 0, 0]}, "points must be a flat list"),
    ({"points": [0.0, 0, 0, 1] * (MAX_INLINE_POINTS + 1)}, "points must be a flat list"),
    ({"points": [0, 0, 0, 1, 0, 1, 1, 1]}, "bad points"),  # times not increasing
    ({"name": "square", "path": "x"}, "unexpected argument 'path'"),
])
def test_refusals_are_fixed_messages(tmp_path, args, message):
    with pytest.raises(ScenarioError) as ei:
        _lib(tmp_path).resolve(args, "paper", 1.0)
    assert ei.value.code == "bad_request" and message in ei.value.message


def test_a_broken_file_is_logged_not_echoed(tmp_path):
    with pytest.raises(ScenarioError) as ei:
        _lib(tmp_path).resolve({"name": "broken"}, "paper", 1.0)
    e = ei.value
    assert e.message == "scenario 'broken' cannot be used (see the ground-station log)"
    assert "secret" not in e.message and str(tmp_path) not in e.message
    assert "secret" in e.detail  # the station's own log says what is wrong


def test_no_directory_means_paper_and_inline_only():
    lib = ScenarioLibrary(None)
    assert lib.names() == ["paper"]
    with pytest.raises(ScenarioError, match="unknown scenario 'square'"):
        lib.resolve({"name": "square"}, "paper", 1.0)
    sc = Scenario.paper(1.0)
    assert lib.resolve(scenario_points(sc), "paper", 1.0).points == sc.points


# ------------------------------------------------------------- scenario files and points


def test_unreadable_scenario_files_are_config_errors(tmp_path, monkeypatch, design):
    b = tmp_path / "bin.csv"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match="not a UTF-8"):
        Scenario.from_file(b)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"0,0,0\n1,\x00,0\n")
    with pytest.raises(ConfigError):
        Scenario.from_file(nul)
    big = tmp_path / "big.csv"
    big.write_text("0,0,0\n" + "#" * (MAX_FILE_BYTES + 1) + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        Scenario.from_file(big)
    ok = tmp_path / "ok.toml"
    ok.write_text("[[point]]\nt = 0\nx = 0\ny = 0\n")
    real_open = Path.open

    def denied(self, *a, **kw):
        if self.name == "ok.toml":
            raise PermissionError(13, "Permission denied")
        return real_open(self, *a, **kw)

    monkeypatch.setattr(Path, "open", denied)
    with pytest.raises(ConfigError, match="cannot read .*Permission denied"):
        Scenario.from_file(ok)
    monkeypatch.undo()
    # through the shell's library: a fixed refusal (the daemon replies bad_request), the
    # file's problem only in the detail for the station's log
    from groundstation.scenarios import ScenarioError, ScenarioLibrary

    with pytest.raises(ScenarioError) as ei:
        ScenarioLibrary(tmp_path).resolve({"name": "bin"}, "paper", 1.0)
    assert ei.value.message == "scenario 'bin' cannot be used (see the ground-station log)"
    assert "UTF-8" in ei.value.detail


def test_scenario_times_precomputed():
    sc = Scenario.paper()
    assert sc._ts == tuple(p[0] for p in sc.points)
    assert sc == Scenario.paper() and "_ts" not in repr(sc)
    lin = Scenario(((0.0, 0.0, 0.0, 1.0), (2.0, 1.0, 0.0, 1.0)), "linear")
    assert lin.at(1.0) == (0.5, 0.0, 1.0) and lin.at(5.0) == (1.0, 0.0, 1.0)
