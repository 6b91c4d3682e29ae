"""The ``genu`` command line as a user runs it: a real process, its stdout, stderr and exit code."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controlcore import kinematics as kin

GENU = shutil.which("genu", path=str(Path(sys.executable).parent)) or "genu"


def genu(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([GENU, *args], capture_output=True, text=True, timeout=timeout, check=False)


def assert_usage_error(res: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert res.returncode == 2, res
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr  # one sentence, no traceback
    assert "Traceback" not in res.stderr
    for f in fragments:
        assert f in lines[0]


def test_pose_json_is_exactly_one_object_with_the_reference_values():
    res = genu("pose", "0.05", "0.73", "0.07", "-0.02", "--json")
    assert res.returncode == 0 and res.stderr == ""
    out = json.loads(res.stdout)
    assert set(out) == {"y", "q", "omega_deg", "omega_min_deg", "pair", "det_jd", "within_limits", "violations"}
    assert out["y"] == [0.05, 0.73, 0.07, -0.02]
    assert out["q"] == pytest.approx([0.765992, 0.777306, 0.768664, 0.736817], abs=1e-6)
    assert out["omega_deg"] == pytest.approx([80.146, 56.114, 52.278, 43.740, 47.576, 3.836], abs=1e-3)
    assert out["omega_min_deg"] == pytest.approx(3.836, abs=1e-3)
    assert out["pair"] == [3, 4]  # limbs numbered 1-4
    assert out["det_jd"] == pytest.approx(0.02729, abs=1e-5)
    assert out["within_limits"] is True and out["violations"] == []


def test_pose_reports_limit_violations():
    res = genu("pose", "0.15", "0.78", "0.4", "0.0", "--json")
    out = json.loads(res.stdout)
    assert out["within_limits"] is False
    assert len(out["violations"]) == 1 and "q13" in out["violations"][0]


def test_pose_human_output_names_the_pair_and_limits():
    res = genu("pose", "0.0166", "0.7076", "0.150447", "0.316777")
    assert res.returncode == 0
    assert "Omega_min  0.136 deg, limbs 3 and 4" in res.stdout
    assert "det J_D    +0.013585" in res.stdout
    assert "within actuator and joint limits" in res.stdout


def test_fk_json_round_trips_the_t1_end_pose():
    y = np.array([0.0166, 0.7076, 0.150447, 0.316777])
    q = kin.inverse_kinematics(y)
    res = genu("fk", *[repr(float(v)) for v in q], "--guess", "0.02", "0.70", "0.15", "0.3", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) == {"y", "iterations", "det_jd"}
    assert out["y"] == pytest.approx(y.tolist(), abs=1e-11)
    assert 1 <= out["iterations"] <= 10
    assert out["det_jd"] == pytest.approx(0.01358, abs=1e-5)


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("pose", "1", "2", "3"), ("expected 4 numbers",)),
        (("pose", "0.05", "x", "0.07", "0"), ("ZM", "number", "'x'")),
        (("pose", "nan", "0.73", "0.07", "0"), ("XM", "finite")),
        (("pose", "0.05", "inf", "0.07", "0"), ("ZM", "finite")),
        (("pose", "0.05", "-0.73", "0.07", "0"), ("no inverse kinematics",)),
        (("pose", "0.05", "0.73", "1.6", "0"), ("no inverse kinematics", "theta")),
        (("fk", "0.7", "0.7", "0.7"), ("expected 4 numbers",)),
        (("fk", "0.7", "0.7", "0.7", "abc"), ("Q42", "number")),
        (("fk", "2", "2", "2", "2"), ("forward kinematics",)),
        (("fk", "0.7", "0.7", "0.7", "0.7", "--guess", "1", "2"), ("--guess",)),
        (("fk", "0.7", "0.7", "0.7", "-0.7"), ("positive",)),
        (
            (
                "fk",
                *map(str, kin.inverse_kinematics([0.05, 0.73, 0.07, -0.02])),
                "--guess",
                "0.0958",
                "0.7331",
                "-0.0508",
                "0.2374",
            ),
            ("assembly mode",),
        ),
        (("demo", "--speed", "-1"), ("--speed",)),
        (("demo", "--profile", "/nonexistent/table.txt"), ("no such file",)),
        (("nonsense",), ("invalid choice",)),
        ((), ("required",)),
    ],
)
def test_bad_input_is_exit_2_and_one_sentence(args, fragments):
    assert_usage_error(genu(*args), *fragments)


def test_demo_rejects_a_bad_table_naming_row_and_column(tmp_path):
    table = tmp_path / "bad.txt"
    table.write_text("0.0383 0.6400 0.1143 0.0635\n0.0383 0.6400 oops 0.0635\n")
    assert_usage_error(genu("demo", "--profile", str(table)), "row 2", "theta")
    table.write_text("0.0383 -0.6400 0.1143 0.0635\n")
    assert_usage_error(genu("demo", "--profile", str(table)), "row 1", "inverse kinematics")


def test_demo_runs_the_simulated_robot_and_prints_live_indices():
    res = genu("demo", "--speed", "0", "--duration", "20")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert "Type II evader" in lines[0]
    ticks = [ln for ln in lines if ln.startswith("t ")]
    assert len(ticks) == 41  # every 0.5 s over 20 s, plus the last tick
    assert "Omega_min" in ticks[0] and "(3-4)" in ticks[-1]
    assert "evader   off" in ticks[0] and "SINGULAR" not in ticks[0]
    assert "evader   off" not in ticks[-1]  # T1 runs into the limbs 3-4 singularity and the evader pushes
    summary = lines[-1]
    assert summary.startswith("done: 2000 ticks")
    lowest = float(summary.split("Omega_min lowest ")[1].split(" deg")[0])
    assert 1.0 <= lowest < 2.0  # kept off the singularity (without the evader T1 reaches 0.13 deg)


def _table(path: Path, rows: list[str], header: str | None = None) -> Path:
    path.write_text(((header + "\n") if header else "") + "\n".join(rows) + "\n")
    return path


T2_ROW = "0.0488 0.7291 0.0726 -0.0240"


@pytest.mark.parametrize(
    ("rows", "header", "fragments"),
    [
        ([T2_ROW, "0.0488 0.7291 0.0726"], None, ("row 2", "3 columns")),
        ([T2_ROW, "0.0488 nan 0.0726 -0.0240"], None, ("row 2", "zm", "not finite")),
        ([T2_ROW, "0.0488 0.7291 abc -0.0240"], None, ("row 2", "theta", "not a number")),
        ([T2_ROW, "0.15 0.78 0.4 0.0"], None, ("row 2", "q13", "maximum")),
        (
            ["0,0.0488,0.7291,0.0726,-0.024", "0.02,0.0488,0.7291,0.0726,-0.024"],
            "t,xm,zm,theta,psi",
            ("row 3", "time", "0.02 s", "--dt"),
        ),
        (["0.0488,0.7291,0.0726"], "xm,zm,theta", ("no column 'psi'",)),
    ],
)
def test_simulate_rejects_bad_tables_naming_row_and_column(tmp_path, rows, header, fragments):
    table = _table(tmp_path / "profile.txt", rows, header)
    assert_usage_error(genu("simulate", str(table), "--out", str(tmp_path / "out")), *fragments)
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_simulate_rejects_bad_patient_specs_and_force_tables(tmp_path):
    table = _table(tmp_path / "p.txt", [T2_ROW] * 5)
    assert_usage_error(genu("simulate", str(table), "--patient", "kick", "--out", str(tmp_path)), "patient")
    force = _table(tmp_path / "f.txt", ["0 0 0 0"] * 4)
    assert_usage_error(genu("simulate", str(table), "--force", str(force), "--out", str(tmp_path)), "4 rows", "5")


def test_simulate_runs_a_csv_profile_with_a_patient_push(tmp_path):
    rows = [f"{k * 0.01:.2f},0.0488,0.7291,0.0726,-0.0240" for k in range(600)]
    table = _table(tmp_path / "hold.csv", rows, "t,xm,zm,theta,psi")
    out = tmp_path / "out"
    res = genu("simulate", str(table), "--patient", "leg,push:psi=5@0.5-3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["ticks"] == 600 and not m["diverged"]
    assert m["max_torque_psi_Nm"] == pytest.approx(5.0, abs=0.3)
    assert m["psi_max_rad"] > -0.024 + 0.05  # the admittance yields to the push
    assert (out / "fig10_psi.png").stat().st_size > 10_000


def test_simulate_shows_a_progress_bar_on_a_terminal(tmp_path):
    import os
    import pty

    table = _table(tmp_path / "p.txt", [T2_ROW] * 300)
    primary, secondary = pty.openpty()
    proc = subprocess.Popen(
        [GENU, "simulate", str(table), "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE,
        stderr=secondary,
        text=True,
    )
    os.close(secondary)
    chunks = []
    while True:
        try:
            data = os.read(primary, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data.decode(errors="replace"))
    proc.communicate(timeout=60)
    os.close(primary)
    shown = "".join(chunks)
    assert proc.returncode == 0
    assert "100%" in shown and "[#########################]" in shown
