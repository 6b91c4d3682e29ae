"""A session as a file: CSV (the stored log lines), JSON, HDF5 and a self-contained HTML report.

Every format carries the same ticks (``controlcore.wire.LOG_COLUMNS``) in SI units (m, rad, N, N·m, s;
``_deg`` columns in degrees); JSON, HDF5 and the report add the session's metadata (``metadata``).
"""

from __future__ import annotations

import html
import io
import json
import math
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy.orm import Session as DbSession

from backend import records
from backend.crud.sessions import get_session
from controlcore.evader import EvaderParams
from controlcore.wire import LOG_COLUMNS, SCHEMA_VERSION
from db.models import Patient, Profile, Schedule, User

REPORT_POINTS = 3000
"""Samples per plotted curve in the report (records.decimated keeps each bucket's worst safety value)."""

H5_DATASETS: dict[str, tuple[str, str]] = {
    "seq": ("int64", "1"),
    "t_s": ("float64", "s"),
    "progress": ("float64", "1"),
    "y_ref": ("float64", "m, m, rad, rad"),
    "y": ("float64", "m, m, rad, rad"),
    "q_ref": ("float64", "m"),
    "q": ("float64", "m"),
    "omega_deg": ("float64", "deg"),
    "omega_min_deg": ("float64", "deg"),
    "pair": ("int8", "1"),
    "det_jd": ("float64", "1"),
    "evader_active": ("bool", "1"),
    "sing_pin": ("bool", "1"),
    "wrench": ("float64", "N, N, N, N·m, N·m, N·m"),
    "f_eva": ("float64", "N"),
    "f_adm": ("float64", "N"),
    "tau": ("float64", "N"),
}
"""HDF5 dataset per records.GROUPS entry: dtype and ``units`` ("1": dimensionless; ``pair``: limb numbers 1-4)."""


def metadata(db: DbSession, session_id: int) -> dict[str, Any]:
    """The session's identity and outcome, JSON-ready (datetimes as ISO 8601 UTC; None when unknown)."""
    s = get_session(db, session_id)
    sched = db.get(Schedule, s.schedule_id)
    assert sched is not None
    patient = db.get(Patient, sched.patient_id)
    profile = db.get(Profile, sched.profile_id)
    therapist = db.get(User, s.created_by) if s.created_by is not None else None
    return {
        "session_id": s.id,
        "session_key": s.session_key,
        "robot": s.robot,
        "schedule_id": sched.id,
        "patient_code": patient.code if patient else None,
        "profile_name": profile.name if profile else None,
        "profile_version": profile.version if profile else None,
        "therapist": therapist.name if therapist else None,
        "started_at": _iso(s.started_at),
        "ended_at": _iso(s.ended_at),
        "outcome": s.outcome,
        "fault": s.fault,
        "ticks": s.ticks_stored,
        "record_complete": s.record_complete,
        "record_note": s.record_note,
        "schema_version": SCHEMA_VERSION,
    }


def _iso(t: datetime | None) -> str | None:
    return None if t is None else t.isoformat()


CSV_TIME_COLUMNS = ["t_from_start_s", "time_utc"]
"""Before the core's columns: the time from the first tick [s] and its UTC time (the session's start plus
that), since the core's ``t_s`` counts from the core's own start."""


def csv_bytes(lines: list[str], started_at: datetime | None) -> bytes:
    """CSV_TIME_COLUMNS and the LOG_COLUMNS header, then every stored line as the core wrote it, behind its
    two times (UTF-8, ``\\n`` endings)."""
    out = [",".join([*CSV_TIME_COLUMNS, *LOG_COLUMNS])]
    if lines:
        t0 = float(lines[0].split(",", 2)[1])
        for line in lines:
            dt = float(line.split(",", 2)[1]) - t0
            when = "" if started_at is None else (started_at + timedelta(seconds=dt)).isoformat(timespec="milliseconds")
            out.append(f"{dt:.3f},{when},{line}")
    return ("\n".join(out) + "\n").encode()


def json_bytes(meta: dict[str, Any], lines: list[str]) -> bytes:
    """``{"session": meta, "columns": LOG_COLUMNS, "rows": [[...], ...]}``, numbers as JSON numbers and a
    missing value (nan) as null.

    The rows are the stored cells themselves: the core writes integers and ``%.9g`` floats, already JSON
    numbers except nan and ±inf, so re-encoding 3 million floats (seconds) is not needed; ``state`` is the
    one text cell and is quoted."""
    s = records.STATE_COLUMN
    rows = []
    for ln in lines:
        cells = ln.split(",", s + 1)
        rows.append(f"[{','.join(cells[:s])},{json.dumps(cells[s])},{cells[s + 1]}]")
    # every cell but state follows a comma, and state is quoted: these can only be whole non-finite cells
    body = ",".join(rows).replace(",nan", ",null").replace(",-inf", ",null").replace(",inf", ",null")
    head = json.dumps({"session": meta, "columns": list(LOG_COLUMNS)})
    return f'{head[:-1]},"rows":[{body}]}}'.encode()


def hdf5_bytes(meta: dict[str, Any], record: records.Record) -> bytes:
    """One dataset per quantity (H5_DATASETS: dtype, ``units`` and ``columns`` attributes, N rows), ``state``
    as fixed-length ASCII; the metadata as attributes of the root (an unknown value is left out)."""
    import h5py  # here, not at the top: it would lengthen every ``genu api`` start for a rare request

    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        for key, value in meta.items():
            if value is not None:
                f.attrs[key] = value
        for name, (dtype, units) in H5_DATASETS.items():
            data = record.group(name)
            ds = f.create_dataset(name, data=data > 0.5 if dtype == "bool" else data.astype(dtype))
            ds.attrs["units"] = units
            ds.attrs["columns"] = list(records.GROUPS[name])
        state = np.char.encode(record.state, "ascii") if len(record) else np.array([], dtype="S1")
        f.create_dataset("state", data=state).attrs["units"] = ""
    return buf.getvalue()


def render(db: DbSession, session_id: int, fmt: str) -> bytes:
    """The session ``session_id`` as ``fmt``: csv, json, hdf5 or report (404 for an unknown session)."""
    lines = records.stored_lines(db, session_id)
    if fmt == "csv":
        return csv_bytes(lines, get_session(db, session_id).started_at)  # the stored text behind its times
    meta = metadata(db, session_id)
    if fmt == "json":
        return json_bytes(meta, lines)
    if fmt == "hdf5":
        return hdf5_bytes(meta, records.parse(session_id, meta["outcome"], lines))
    record = records.parse(session_id, meta["outcome"], lines, records.ANALYSIS)
    return report_html(meta, record, records.summary(record))


# ---------------------------------------------------------------- report
def _svg(fig: Any) -> str:
    import matplotlib

    buf = io.StringIO()
    # text as <text>, not glyph outlines: a fifth of the rendering time, and the labels stay searchable.
    # rcParams are process-wide: a report drawn at the same moment may get outlines for a label or two.
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    return text[text.index("<svg") :]  # inline: without the XML declaration and DOCTYPE


def _figure(rows: int) -> tuple[Any, Any]:
    """A matplotlib figure of ``rows`` stacked axes sharing time; fixed margins, since a layout engine would
    double the rendering time."""
    # imported here, not at the top: matplotlib would lengthen every ``genu api`` start for a rare request.
    # Figure without pyplot: no global figure registry, so the thread pool may plot several reports at once.
    from matplotlib.figure import Figure

    height = 1.9 * rows + 0.8
    fig = Figure(figsize=(9, height))
    fig.subplots_adjust(left=0.11, right=0.98, top=1 - 0.35 / height, bottom=0.5 / height, hspace=0.12)
    return fig, fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]


def _plots(d: dict[str, np.ndarray]) -> list[str]:
    """The report's four plots as inline SVG, from ``records.decimated`` samples; time from the first tick [s]."""
    t = d["t_s"] - d["t_s"][0] if len(d["t_s"]) else d["t_s"]
    labels = ("x_m", "z_m", "θ", "ψ")
    shown = (
        "anterior-posterior x_m [mm]",
        "vertical z_m [mm]",
        "flexion tilt θ [deg]",
        "knee rotation ψ [deg]",
    )

    fig, axes = _figure(4)
    for i, ax in enumerate(axes):
        ax.plot(t, d["y_ref"][:, i] * TO_SHOWN[i], color="0.6", lw=1, ls="--", label="reference")
        ax.plot(t, d["y"][:, i] * TO_SHOWN[i], color="C0", lw=1, label="measured")
        ax.set_ylabel(shown[i], fontsize="small")
    axes[0].set_title("Range of motion")
    axes[0].legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time [s]")
    rom = _svg(fig)

    fig, (ax,) = _figure(1)
    ax.plot(t, d["force_n"], color="C3", lw=1)
    ax.set_title("Interaction force |F|")
    ax.set_ylabel("[N]")
    ax.set_xlabel("time [s]")
    force = _svg(fig)

    fig, (ax,) = _figure(1)
    ax.plot(t, d["omega_min_deg"], color="C0", lw=1, label="Ω_min")
    ax.axhline(EvaderParams.omega_lim_deg, color="r", ls="--", lw=1, label=f"limit {EvaderParams.omega_lim_deg:g} deg")
    ax.fill_between(
        t, 0, 1, where=d["evader_active"], step="post", color="C1", alpha=0.25, lw=0,
        transform=ax.get_xaxis_transform(), label="evader active",
    )  # fmt: skip
    ax.set_title("Singularity margin Ω_min")
    ax.set_ylabel("[deg]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize="small")
    omega = _svg(fig)

    fig, (ax_m, ax_rad) = _figure(2)
    for i in (0, 1):
        ax_m.plot(t, d["tracking_err"][:, i] * TO_SHOWN[i], lw=1, label=labels[i].split()[0])
    for i in (2, 3):
        ax_rad.plot(t, d["tracking_err"][:, i] * TO_SHOWN[i], lw=1, label=labels[i].split()[0])
    ax_m.set_title("Off the planned movement (tracking error y - y_ref)")
    ax_m.set_ylabel("[mm]")
    ax_rad.set_ylabel("[deg]")
    ax_rad.set_xlabel("time [s]")
    for ax in (ax_m, ax_rad):
        ax.legend(loc="upper right", fontsize="small")
    return [rom, force, omega, _svg(fig)]


TO_SHOWN = (1000.0, 1000.0, 180.0 / math.pi, 180.0 / math.pi)
"""Per DOF, SI (m, m, rad, rad) to the therapist's units (mm, mm, deg, deg)."""
PER_DOF = ("rom", "rom_range", "tracking_rms", "tracking_max")


def _shown(key: str, v: Any) -> Any:
    """A summary value in the therapist's units: per-DOF values (or [min, max] pairs) in mm and deg."""
    if key not in PER_DOF or v is None:
        return v

    def scaled(x: Any, i: int) -> Any:
        if x is None:
            return None
        return [y * TO_SHOWN[i] for y in x] if isinstance(x, list) else x * TO_SHOWN[i]

    if isinstance(v, dict):  # {"xm": [min, max], ...} in DOF order
        return {k: scaled(x, i) for i, (k, x) in enumerate(v.items())}
    return [scaled(x, i) for i, x in enumerate(v)]


def _when(iso: str | None) -> str | None:
    """An ISO time as "2026-12-18 23:36:05 UTC" (the report does not know the reader's time zone)."""
    return None if iso is None else datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M:%S UTC")


def _cell(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.1f}" if abs(v) >= 10 else f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(_cell(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k} {_cell(x)}" for k, x in v.items())
    return str(v)


def _record_state(meta: dict[str, Any]) -> str:
    if meta["record_complete"] is None:
        return "still being stored"
    return "complete" if meta["record_complete"] else f"incomplete: {meta['record_note']}"


def _table(rows: list[tuple[str, Any]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_cell(v))}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


SUMMARY_LABELS = (
    ("ticks", "ticks"),
    ("duration_s", "duration [s]"),
    ("rom", "range of motion [min, max] (mm, mm, deg, deg)"),
    ("rom_range", "range of motion: max - min (mm, mm, deg, deg)"),
    ("force_peak_n", "interaction force peak [N]"),
    ("force_mean_n", "interaction force mean [N]"),
    ("torque_peak_nm", "interaction torque peak [N·m]"),
    ("evader_time_s", "evader active [s]"),
    ("evader_entries", "evader entries"),
    ("sing_pin_time_s", "singularity pin [s]"),
    ("omega_min_deg_min", "least Ω_min [deg]"),
    ("det_jd_min", "least |det J_D|"),
    ("tracking_rms", "off the planned movement, RMS (mm, mm, deg, deg)"),
    ("tracking_max", "off the planned movement, max |y - y_ref| (mm, mm, deg, deg)"),
)

_STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 2em auto; max-width: 60em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; font-weight: 600; }
figure { margin: 1em 0; } svg { max-width: 100%; height: auto; }
"""


def report_html(meta: dict[str, Any], record: records.Record, summary: dict[str, Any]) -> bytes:
    """One HTML page without external assets: the metadata and summary tables and four inline SVG plots
    (range of motion y and y_ref, |F|, Ω_min with its limit and the evader-active stretches, tracking
    error), over at most REPORT_POINTS samples."""
    session_rows = [
        ("session", f"{meta['session_id']} ({meta['session_key']})"),
        ("patient", meta["patient_code"]),
        ("profile", f"{meta['profile_name']} v{meta['profile_version']}"),
        ("robot", meta["robot"]),
        ("therapist", meta["therapist"]),
        ("started", _when(meta["started_at"])),
        ("ended", _when(meta["ended_at"])),
        ("outcome", meta["outcome"]),
        ("fault", meta["fault"]),
        ("record", _record_state(meta)),
    ]
    plots = "".join(f"<figure>{svg}</figure>" for svg in _plots(records.decimated(record, REPORT_POINTS)))
    title = html.escape(f"genu session {meta['session_id']} – patient {meta['patient_code']}")
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f"<style>{_STYLE}</style></head><body><h1>{title}</h1>"
        f"<h2>Session</h2>{_table(session_rows)}"
        f"<h2>Summary</h2>{_table([(label, _shown(key, summary[key])) for key, label in SUMMARY_LABELS])}"
        f"<h2>Plots</h2>{plots}</body></html>\n"
    )
    return page.encode()
