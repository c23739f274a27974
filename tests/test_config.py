"""Bad input ends with exit code 2 and one line naming the file, the key, the value and what is allowed."""

from __future__ import annotations

import pytest

from lab.config import load_scenario, parse_override
from lab.errors import UserError


def _one_line_error(proc) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _scenario_file(tmp_path, body: str):
    p = tmp_path / "bad.toml"
    p.write_text('[scenario]\nkind = "random-walk"\n' + body)
    return p


def test_unknown_scenario(lab_cmd):
    line = _one_line_error(lab_cmd("run", "no-such-scenario"))
    assert "no-such-scenario" in line and "random-walk" in line  # lists what is allowed


def test_missing_file(lab_cmd, tmp_path):
    line = _one_line_error(lab_cmd("run", str(tmp_path / "missing.toml")))
    assert "missing.toml" in line and "does not exist" in line


@pytest.mark.parametrize("body, words", [
    ("[field]\nlenght = 5.0\n", ["bad.toml", "[field]", "lenght", "allowed keys", "length"]),
    ("[field]\nlength = 'long'\n", ["bad.toml", "[field]", "length", "'long'", "a number in [2, 20]"]),
    ("[field]\nlength = 99.0\n", ["bad.toml", "length", "99", "[2, 20]"]),
    ("[robot]\nmass = true\n", ["bad.toml", "mass", "true", "a number"]),
    ("[task]\nkind = 'dance'\n", ["bad.toml", "kind", "'dance'", "'shoot'", "'reach'", "'explore'"]),
    ("[placement]\nrobot_x = [1.0]\n", ["bad.toml", "robot_x", "list of 2 values"]),
    ("[nosuch]\nx = 1\n", ["bad.toml", "unknown section [nosuch]", "field"]),
    ("[field\n", ["bad.toml", "not valid TOML"]),
])
def test_bad_values_in_a_file(lab_cmd, tmp_path, body, words):
    line = _one_line_error(lab_cmd("run", str(_scenario_file(tmp_path, body)), "--steps", "5"))
    for w in words:
        assert w in line, (w, line)


@pytest.mark.parametrize("flag, words", [
    ("field.length=abc", ["--set field.length", "'abc'", "a number in [2, 20]"]),
    ("field.length=1", ["--set field.length", "= 1", "[2, 20]"]),
    ("field.nokey=1", ["--set field.nokey", "unknown key 'nokey'", "length"]),
    ("nosection.key=1", ["unknown section 'nosection'", "field"]),
    ("justtext", ["must look like section.key=value"]),
    ("run.steps=0", ["--set run.steps", "= 0", ">= 1"]),
])
def test_bad_values_with_set(lab_cmd, flag, words):
    line = _one_line_error(lab_cmd("run", "random-walk", "--set", flag))
    for w in words:
        assert w in line, (w, line)


@pytest.mark.parametrize("args, words", [
    (["--steps", "0"], ["--steps", "'0'", ">= 1"]),
    (["--seed", "x"], ["--seed", "'x'"]),
    (["--trials", "3"], ["--trials does not apply"]),
])
def test_bad_flags(lab_cmd, args, words):
    line = _one_line_error(lab_cmd("run", "random-walk", *args))
    for w in words:
        assert w in line, (w, line)


def test_extends_merges_the_base_and_overrides_win():
    s = load_scenario("random-walk", ["field.length=6.0", "noise.pixel_sigma=2"])
    assert s.field.length == 6.0 and s.field.width == 3.5  # width from _world.toml
    assert s.noise.pixel_sigma == 2.0 and isinstance(s.noise.pixel_sigma, float)
    assert s.walk.hold_max == 40


def test_override_parsing():
    assert parse_override("run.steps=20") == ("run", "steps", 20)
    assert parse_override("field.goal_color=yellow") == ("field", "goal_color", "yellow")
    assert parse_override("placement.robot_x=[0, 1]") == ("placement", "robot_x", [0, 1])
    with pytest.raises(UserError):
        parse_override("nodot=1")


def test_cross_field_check():
    with pytest.raises(UserError, match="lower bound"):
        load_scenario("random-walk", ["placement.robot_x=[1.0, 0.0]"])


def test_overrides_that_agree_only_together_are_accepted_and_a_cross_key_error_names_them():
    """A section's cross-key check runs on the merged table: four layers and four module caps, each given by
    --set, load (each alone would not agree with the file's other key); a disagreement names the flags."""
    layers = ('graph.layers=["ball = perspective/ball", "goal = perspective/goal", '
              '"ball x goal = multiplicative(ball, goal)", "ball L2 = single(ball)"]')
    sc = load_scenario("ch5-navigate", [layers, "graph.max_modules=[10, 10, 2, 3]"])
    assert [s.max_modules for s in sc.graph.specs()] == [10, 10, 2, 3]
    with pytest.raises(UserError) as e:
        load_scenario("ch5-navigate", ["graph.max_modules=[10, 10]"])
    msg = str(e.value)
    assert "\n" not in msg and "--set graph.max_modules" in msg and "one number per layer (3 layers)" in msg


def test_scenarios_lists_every_file(lab_cmd):
    proc = lab_cmd("scenarios")
    assert proc.returncode == 0
    for name in ("random-walk", "pca-goal", "approach"):
        assert name in proc.stdout
    assert "_world" not in proc.stdout


def test_help_documents_subcommands(lab_cmd):
    out = lab_cmd("--help").stdout
    for sub in ("scenarios", "run", "bench", "serve"):
        assert sub in out
    out = lab_cmd("run", "--help").stdout
    for flag in ("--seed", "--seeds", "--steps", "--trials", "--set", "--out", "--record"):
        assert flag in out
