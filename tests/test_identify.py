"""`oscid identify`: one arm file in, its factors, stds, statuses and compensation errors out (issue 27 item 5)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from oscid.cli import main as oscid_main
from oscid.identify import Identification, identify, implied_compensation_error, write_result

#: A 3-link arm: a vertical first axis (its body is unseen) and two parallel horizontal ones.
ARM = """
<mujoco>
  <worldbody>
    <body name="turret">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" fromto="0 0 0 0 0 0.1" size="0.06" mass="3"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.05 0 0.5" size="0.04" mass="2"/>
        <body name="fore" pos="0.05 0 0.5">
          <joint name="elbow" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0 0.03 0.4" size="0.03" mass="1.2"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def arm_file(tmp_path_factory):  # noqa: ANN001, ANN201
    path = tmp_path_factory.mktemp("arm") / "arm.xml"
    path.write_text(ARM)
    return path


def test_identify_finds_the_file_models_factors_with_a_std_that_covers_them(arm_file):
    ident = identify(arm_file, budget=12)
    assert ident.bodies == ["turret", "upper", "fore"]
    assert ident.status == ["unseen", "identified", "identified"]
    assert math.isnan(ident.factors[0])  # nothing sees the turret's mass
    np.testing.assert_allclose(ident.factors[1:], 1.0, atol=1e-6)
    assert np.all(np.abs(ident.factors[1:] - 1.0) <= 3 * ident.std[1:] + 1e-12)
    assert ident.compensation_error < 1e-6
    assert ident.experiments <= 12 and ident.falls == 0
    assert len(ident.trace) == ident.experiments
    np.testing.assert_array_equal(ident.trace[-1]["factor"][1:], ident.factors[1:])


def test_the_trace_holds_the_factors_each_experiment_ran_at(arm_file):
    """The figure and result.json show where the search ran, not only the estimate it ends with: experiment k's
    design is the k-th factors the objective ran, inside the box searched."""
    from search.objective import Objective

    ran: list[np.ndarray] = []
    evaluate = Objective.evaluate_batch

    def spy(self, factors, **kwargs):  # noqa: ANN001, ANN003, ANN202
        ran.extend(np.atleast_2d(np.asarray(factors, dtype=float)))
        return evaluate(self, factors, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Objective, "evaluate_batch", spy)
        ident = identify(arm_file, budget=12)
    designs = np.array([row["design"] for row in ident.trace])
    np.testing.assert_array_equal(designs, np.array(ran))
    assert designs.shape == (ident.experiments, 3) and np.all((designs >= 0.5) & (designs <= 2.5))
    assert np.isnan(ident.trace[0]["factor"]).all()  # the first experiment has no estimate yet: its design shows


def test_a_randomised_truth_is_found_relative_to_itself(arm_file):
    """With randomize the truth differs from the file; the factors are relative to it, and the implied error is
    computed from the file's model (what a user has), never from the drawn truth."""
    ident = identify(arm_file, budget=12, randomize=0.3, seed=4)
    np.testing.assert_allclose(ident.factors[1:], 1.0, atol=1e-6)
    assert ident.compensation_error < 1e-6


def test_the_implied_error_is_two_std_of_the_gravity_torque():
    torques = np.array([[0.0, 0.0], [2.0, 1.0], [1.0, -1.0]])  # body 0 unseen: no torque anywhere
    std = np.array([np.inf, 0.01, 0.02])
    got = implied_compensation_error(std, torques, scale=3.0)
    want = max(2 * math.hypot(0.01 * 2.0, 0.02 * 1.0), 2 * math.hypot(0.01 * 1.0, 0.02 * 1.0)) / 3.0
    assert got == pytest.approx(want, rel=1e-12)
    assert implied_compensation_error(np.array([0.0, np.inf, 0.0]), torques, scale=3.0) == math.inf


def test_the_command_prints_the_table_and_writes_json_and_figure(arm_file, tmp_path, capsys):
    out = tmp_path / "result.json"
    assert oscid_main(["identify", str(arm_file), "--budget", "12", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "upper" in printed and "identified" in printed and "unseen" in printed
    data = json.loads(out.read_text())
    assert data["kind"] == "oscid-identify" and data["strategy"] == "response-fit"
    assert [b["name"] for b in data["bodies"]] == ["turret", "upper", "fore"]
    assert data["bodies"][0]["factor"] is None and data["bodies"][0]["std"] == "inf"
    assert abs(data["bodies"][1]["factor"] - 1.0) < 1e-6
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind


def test_an_earlier_result_of_ours_is_replaced_whole(tmp_path):
    out = tmp_path / "r.json"
    write_result(_tiny(), out)
    again = _tiny()
    again.experiments = 7
    write_result(again, out)
    assert json.loads(out.read_text())["experiments"] == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.png"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--strategy", "nope"], "unknown strategy 'nope'"),
        (["--budget", "0"], "argument --budget"),
        (["--out", "result.txt"], "give a .json file"),
        (["--pose", "a,b"], "argument --pose"),
        (["--lock", "yaw", "--env-option", 'lock=["yaw"]'], "--lock and --env-option lock"),
        (["--push", "0,0.1"], "push"),
    ],
)
def test_bad_flags_are_one_line_with_exit_2(arm_file, tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.chdir(tmp_path)
    assert oscid_main(["identify", str(arm_file), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("oscid identify: error:") and message in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_file_that_is_not_ours_is_never_overwritten(arm_file, tmp_path, capsys):
    out = tmp_path / "notes.json"
    out.write_text('{"mine": true}\n')
    assert oscid_main(["identify", str(arm_file), "--budget", "12", "--out", str(out)]) == 2
    assert "is not an oscid identify result" in capsys.readouterr().err
    assert out.read_text() == '{"mine": true}\n'
    assert not out.with_suffix(".png").exists()


def _tiny() -> Identification:
    return Identification(
        model="m.xml",
        strategy="response-fit",
        bodies=["a"],
        factors=np.array([np.nan]),
        std=np.array([np.inf]),
        status=["unseen"],
        experiments=1,
        falls=0,
        implied_compensation_error=0.0,
        compensation_error=0.0,
        trace=[{"factor": [np.nan], "std": [np.inf]}],
    )


def test_the_result_type_round_trips_to_plain_json():
    ident = _tiny()
    text = json.dumps(ident.to_json(), allow_nan=False)  # strict JSON: no NaN or Infinity tokens
    assert json.loads(text)["bodies"] == [{"name": "a", "factor": None, "std": "inf", "status": "unseen"}]


def test_package_dirs_reach_the_loader(arm_file, tmp_path, capsys):
    """--package-dir is the env's package_dirs (checked by the loader: a folder that is not there is one line)."""
    missing = tmp_path / "no_such_packages"
    assert oscid_main(["identify", str(arm_file), "--package-dir", str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert "package_dirs must be folders" in err and str(missing) in err and "\n" not in err
