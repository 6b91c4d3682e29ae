"""First-run content for ``genu up``: a demo therapist, a demo patient and the lab's T1 and T2 profiles.

The password is generated once and kept beside the database (mode 0600), so every later ``genu up``
prints the same credentials; nothing is created twice.
"""

from __future__ import annotations

import gzip
import secrets
from dataclasses import dataclass
from datetime import date
from importlib import resources
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.crud.patients import create_patient
from backend.crud.profiles import create_profile
from backend.crud.users import create_user
from controlcore.tables import LAB_TABLES
from db.models import Patient, Profile, User

DEMO_USER = "demo"
DEMO_PATIENT = "DEMO-001"
PROFILES = {  # profile name -> (position table, force table or None): the paper's two experiments
    "T1 lab (singular stretch)": ("T1", None),
    "T2 lab (static pose, force)": ("T2", "T2_force"),
}


@dataclass(frozen=True)
class DemoAccount:
    name: str
    password: str
    created: bool


def _lab_text(key: str) -> bytes:
    raw = resources.files("controlcore").joinpath(f"data/{LAB_TABLES[key]}.txt.gz").read_bytes()
    return gzip.decompress(raw)


def _password(path: Path) -> str:
    if path.is_file():
        return path.read_text(encoding="utf-8").strip()
    path.parent.mkdir(parents=True, exist_ok=True)
    password = secrets.token_urlsafe(12)
    path.touch(mode=0o600)
    path.write_text(password + "\n", encoding="utf-8")
    return password


def seed(db: Session, credentials_file: Path) -> DemoAccount:
    """Create what is missing of the demo content and return the demo account's credentials."""
    password = _password(credentials_file)
    user = db.scalar(select(User).where(User.name == DEMO_USER))
    created = user is None
    if user is None:
        user = create_user(db, None, DEMO_USER, "therapist", password)
    patient = db.scalar(select(Patient).where(Patient.code == DEMO_PATIENT))
    if patient is None:
        patient = create_patient(
            db,
            user,
            {
                "code": DEMO_PATIENT,
                "name": "Demo patient",
                "date_of_birth": date(1970, 1, 1),
                "side": "right",
                "notes": "created by genu up",
            },
        )
    for name, (position, force) in PROFILES.items():
        if db.scalar(select(Profile.id).where(Profile.name == name)) is None:
            create_profile(db, user, name, _lab_text(position), _lab_text(force) if force else None, 0.01, patient.id)
    return DemoAccount(DEMO_USER, password, created)
