"""The paper's experiments (sec. VII) reproduced on the simulated robot, through ``genu experiment``.

The four runs go in parallel (one process each) once per test session; the tests assert the paper's
facts on their metrics.json and check the trace and the figures a lab engineer opens.
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest

from controlcore.experiment import TRACE_COLUMNS
from tests.test_cli import GENU

RUNS = {("T1", "on"), ("T1", "off"), ("T2", "on"), ("T2", "off")}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[tuple[str, str], Path]:
    root = tmp_path_factory.mktemp("experiments")
    procs = {}
    for name, evader in sorted(RUNS):
        out = root / f"{name}_{evader}"
        procs[(name, evader)] = (
            out,
            subprocess.Popen(
                [GENU, "experiment", name, "--evader", evader, "--out", str(out), "--seed", "0"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            ),
        )
    dirs = {}
    for key, (out, proc) in procs.items():
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr
        assert f"wrote {out}/" in stdout
        dirs[key] = out
    return dirs


def metrics(runs, name: str, evader: str) -> dict:
    return json.loads((runs[(name, evader)] / "metrics.json").read_text())


def test_t1_with_the_evader_matches_the_paper(runs):
    m = metrics(runs, "T1", "on")
    assert not m["diverged"]
    start, end = m["evader_active_s"]
    assert abs(start - 15.0) <= 3.0 and abs(end - 36.0) <= 3.0  # "from about 15 s to about 36 s"
    assert m["limbs"] == [3, 4]
    assert m["directions"] == [1, -1]
    dq3, dq4 = m["delta_q_max_m"][2], m["delta_q_max_m"][3]
    assert 0.002 <= dq3 <= 0.008 and 0.002 <= dq4 <= 0.008  # "Delta q = 4 mm"
    assert m["omega_min_deg_min"] >= 1.0
    assert m["omega_min_deg_after_charge"] >= 1.8  # converges to the 2 deg limit
    assert m["ticks"] == 4755


def test_t1_without_the_evader_falls_into_the_singularity(runs):
    m = metrics(runs, "T1", "off")
    assert m["omega_min_deg_min"] < 0.5
    assert m["evader_active_s"] is None


def test_t2_with_the_evader_stays_stable_up_to_20_nm(runs):
    m = metrics(runs, "T2", "on")
    assert not m["diverged"]
    assert m["max_torque_psi_Nm"] >= 19.5  # the patient's 20 N·m ramp, net of the passive leg
    assert m["omega_min_deg_min"] >= 1.0
    assert m["psi_max_rad"] < 0.25
    assert m["limbs"] == [3, 4]
    assert m["ticks"] == 8001


def test_t2_without_the_evader_diverges_before_20_nm(runs):
    m = metrics(runs, "T2", "off")
    assert m["diverged"]
    assert m["max_torque_psi_Nm"] < 20.0
    assert m["ticks"] < 8001  # stopped when it diverged


def test_trace_and_figures_are_written(runs):
    out = runs[("T1", "on")]
    with (out / "trace.csv").open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    assert header == TRACE_COLUMNS
    assert len(rows) == 4755
    t = [float(r[0]) for r in rows[:3]]
    assert t == pytest.approx([0.0, 0.01, 0.02])
    active = [float(r[header.index("evader_active")]) for r in rows]
    assert 0.0 in active and 1.0 in active
    for name in (
        "fig07_limb_positions",
        "fig08_evader_forces",
        "fig09_indices",
        "fig10_psi",
        "fig11_torque",
        "fig12_omega_min",
        "fig13_couplings",
    ):
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
