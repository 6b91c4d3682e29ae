"""The deployment files (docker-compose.yml, Dockerfile, deploy/), checked without a Docker engine: the services
and their wiring, pinned images, configuration by environment only, every genu command line against the real
parser, and the router's config as Zenoh reads it. ``docker compose config`` runs too where the CLI has compose."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
import zenoh

import genu_cli
from backend.config import Settings
from controlcore.service import REALTIME_PRIORITY
from controlcore.zenoh_access import acl

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
ROUTER_CONFIG = ROOT / "deploy" / "zenoh" / "router.json5"
SERVICES = {"postgres", "zenoh", "backend", "core-genu1", "core-genu2", "viewer"}
GENU_SERVICES = ("backend", "core-genu1", "core-genu2", "viewer")
CORES = ("core-genu1", "core-genu2")
ROUTER_ENDPOINT = "tcp/zenoh:7447"

# compose's interpolation: $$ is a literal $, ${VAR:-default} / ${VAR-default} fall back to the default, and
# ${VAR} / ${VAR:?message} have none
_VAR = re.compile(r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}")


def interpolate(value: object, env: dict[str, str]) -> object:
    """``value`` (a compose document or part of one) with every variable resolved from ``env``, or its default."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def resolve(m: re.Match[str]) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, default = m.groups()
        if name in env and not (op and op.startswith(":") and env[name] == ""):
            return env[name]
        if op is None or op.endswith("?"):
            raise KeyError(f"${{{name}}} has no default")
        return default

    return _VAR.sub(resolve, value)


@pytest.fixture(scope="module")
def raw() -> dict:
    return yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))


SECRETS = {"POSTGRES_PASSWORD": "a-password-of-its-own"}
"""The variables without a default: compose refuses to start without them."""


@pytest.fixture(scope="module")
def services(raw: dict) -> dict[str, dict]:
    """The services as ``docker compose up`` with only the secrets set sees them."""
    return interpolate(raw, SECRETS)["services"]


def option(argv: list[str], flag: str) -> list[str]:
    """Every value given to ``flag`` on a command line."""
    return [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == flag]


def container_port(mapping: str) -> str:
    return mapping.rsplit(":", 1)[-1]


def test_the_stack_has_its_services_and_named_volumes(raw, services):
    assert set(services) == SERVICES
    assert set(raw["volumes"]) == {"pgdata", "core-genu1-logs", "core-genu2-logs"}
    assert services["postgres"]["volumes"] == ["pgdata:/var/lib/postgresql/data"]


def test_every_image_is_pinned(services):
    for name, svc in services.items():
        tag = svc["image"].partition(":")[2]
        assert tag and tag != "latest", f"{name}: {svc['image']} is not pinned"
    assert services["postgres"]["image"] == "postgres:15"
    # the router speaks the Zenoh protocol of the release the Python clients are locked to
    assert services["zenoh"]["image"] == f"eclipse/zenohd:{importlib.metadata.version('eclipse-zenoh')}"
    for name in GENU_SERVICES:
        assert services[name]["build"] == "." and services[name]["image"] == services["backend"]["image"], name


def test_postgres_is_healthchecked_and_the_backend_waits_for_it_and_the_router(services):
    check = services["postgres"]["healthcheck"]
    assert check["test"][0] == "CMD-SHELL" and check["test"][1].startswith("pg_isready ")
    assert services["backend"]["depends_on"] == {
        "postgres": {"condition": "service_healthy"},
        "zenoh": {"condition": "service_healthy"},
    }
    for name in (*CORES, "viewer"):
        assert services[name]["depends_on"] == {"zenoh": {"condition": "service_healthy"}}, name


def test_configuration_is_by_environment_only(raw, services, monkeypatch):
    interpolate(raw, SECRETS)  # raises if another variable has no default: the stack starts with the secrets alone
    for name, svc in services.items():
        assert "env_file" not in svc, name
        binds = [v for v in svc.get("volumes", []) if v.startswith(("./", "/"))]
        assert binds == (["./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro"] if name == "zenoh" else []), name
    env = services["backend"]["environment"]
    for key in list(os.environ):
        if key.startswith("GENU_"):
            monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, str(value))
    settings = Settings()
    pg = services["postgres"]["environment"]
    assert settings.database_url == (
        f"postgresql+psycopg://{pg['POSTGRES_USER']}:{pg['POSTGRES_PASSWORD']}@postgres:5432/{pg['POSTGRES_DB']}"
    )
    assert settings.zenoh_mode == "client" and settings.zenoh_endpoints == [ROUTER_ENDPOINT]
    assert settings.robot_ids == [name.removeprefix("core-") for name in CORES]
    viewer_host_port = services["viewer"]["ports"][0].split(":")[0]
    assert settings.viewer_url == f"http://localhost:{viewer_host_port}"
    # one variable sets the database's password on both sides
    shared = interpolate(raw, {"POSTGRES_PASSWORD": "s3cret"})["services"]
    assert shared["postgres"]["environment"]["POSTGRES_PASSWORD"] == "s3cret"
    assert ":s3cret@postgres:" in shared["backend"]["environment"]["GENU_DATABASE_URL"]


def test_the_database_password_has_no_default_and_compose_says_so(raw):
    text = COMPOSE.read_text(encoding="utf-8")
    assert ":-genu}@" not in text and "POSTGRES_PASSWORD:-" not in text and "POSTGRES_PASSWORD-" not in text
    for empty in ({}, {"POSTGRES_PASSWORD": ""}):  # unset or empty: both refused (":?")
        with pytest.raises(KeyError, match="POSTGRES_PASSWORD"):
            interpolate(raw, empty)
    env = raw["services"]["postgres"]["environment"]["POSTGRES_PASSWORD"]
    assert env.startswith("${POSTGRES_PASSWORD:?") and "set POSTGRES_PASSWORD" in env
    assert "${POSTGRES_PASSWORD:?" in raw["services"]["backend"]["environment"]["GENU_DATABASE_URL"]


def _subcommands() -> set[str]:
    parser = genu_cli.build_parser()
    # argparse has no public accessor for its subcommands
    return {n for a in parser._actions if isinstance(a, argparse._SubParsersAction) for n in a.choices}


def _parse(argv: list[str], capsys: pytest.CaptureFixture[str]) -> argparse.Namespace:
    assert argv[0] == "genu", argv
    assert argv[1] in _subcommands(), f"genu {argv[1]} is not a genu subcommand"
    try:
        return genu_cli.build_parser().parse_args(argv[1:])
    except SystemExit:
        pytest.fail(f"{' '.join(argv)}: {capsys.readouterr().err}")


@pytest.mark.parametrize("name", GENU_SERVICES)
def test_every_genu_command_line_parses_and_joins_the_router(name, services, capsys):
    svc = services[name]
    argv = svc["command"]
    args = _parse(argv, capsys)
    # the API reaches the router through GENU_ZENOH_* (test above); the rest name it on their command line
    assert option(argv, "--mode") == ([] if name == "backend" else ["client"])
    assert option(argv, "--connect") == ([] if name == "backend" else [ROUTER_ENDPOINT])
    assert option(argv, "--host") == ([] if name in CORES else ["0.0.0.0"])  # reachable from outside the container
    published = {container_port(p) for p in svc.get("ports", [])}
    if name in CORES:
        assert args.func is genu_cli.cmd_core and args.mode == "client" and args.connect == [ROUTER_ENDPOINT]
        assert args.robot == name.removeprefix("core-")
        assert svc["volumes"] == [f"{name}-logs:{args.log_dir}"]  # the session logs are on the volume
        assert svc["restart"] == "unless-stopped" and svc["init"] is True
        assert svc["ulimits"]["rtprio"] == REALTIME_PRIORITY
        assert not published
    else:
        assert published == {str(args.port)}


def test_the_image_s_default_command_parses(capsys):
    cmd = [ln for ln in (ROOT / "Dockerfile").read_text(encoding="utf-8").splitlines() if ln.startswith("CMD ")]
    assert len(cmd) == 1
    args = _parse(json.loads(cmd[0].removeprefix("CMD ")), capsys)
    assert args.func is genu_cli.cmd_api and args.host == "0.0.0.0"


def test_the_router_config_is_valid_for_zenoh_and_matches_the_compose_file(services):
    cfg = zenoh.Config.from_file(str(ROUTER_CONFIG))
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    listen = json.loads(cfg.get_json("listen/endpoints"))
    assert listen == ["tcp/0.0.0.0:7447"]
    svc = services["zenoh"]
    mount = svc["volumes"][0].split(":")[1]
    assert svc["command"] == ["-c", mount]
    assert ROUTER_ENDPOINT.rsplit(":", 1)[1] == "7447" and "ports" not in svc  # reachable on the stack's network only
    assert ":1D17 " in svc["healthcheck"]["test"][1]  # 7447 in /proc/net/tcp's hexadecimal
    # it admits the clinic's identities only (the users secret), under the rules of controlcore.zenoh_access
    assert svc["secrets"] == ["zenoh_users"]
    assert json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")) == "/run/secrets/zenoh_users"
    ref = zenoh.Config()  # as Zenoh reads the rules of controlcore.zenoh_access (it fills in its defaults)
    ref.insert_json5("access_control", json.dumps(acl("*", router=True)))
    assert json.loads(cfg.get_json("access_control")) == json.loads(ref.get_json("access_control"))


def test_every_genu_service_joins_zenoh_as_its_own_identity(raw, services):
    files = {name: spec["file"] for name, spec in raw["secrets"].items()}
    assert set(files) == {"zenoh_users", "zenoh_backend", "zenoh_core", "zenoh_viewer"}
    folder = interpolate(raw["secrets"], {})["zenoh_users"]["file"].rsplit("/", 1)[0]
    assert folder == "./deploy/secrets" and all(f.endswith(n.removeprefix("zenoh_")) for n, f in files.items())
    assert services["backend"]["environment"]["GENU_ZENOH_CREDENTIALS"] == "/run/secrets/zenoh_backend"
    for name, ident in (("backend", "backend"), ("viewer", "viewer"), *((c, "core") for c in CORES)):
        assert services[name]["secrets"] == [f"zenoh_{ident}"], name
        if name != "backend":
            assert option(services[name]["command"], "--zenoh-credentials") == [f"/run/secrets/zenoh_{ident}"]
    for ignore in (".gitignore", ".dockerignore"):  # the credentials stay out of git and out of the image
        assert "deploy/secrets" in (ROOT / ignore).read_text(encoding="utf-8"), ignore


def test_the_dockerfile_installs_the_lock_with_hashes_and_runs_as_a_user():
    lines = [ln.strip() for ln in (ROOT / "Dockerfile").read_text(encoding="utf-8").splitlines()]
    assert "FROM python:3.11-slim" in lines
    assert "RUN pip install --require-hashes -r requirements.lock" in lines
    assert any(ln.startswith("&& pip install --no-deps -e .") for ln in lines)  # after the compiler's install
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    ignored = (ROOT / ".dockerignore").read_text(encoding="utf-8").split()
    assert {".git", ".venv"} <= set(ignored)  # else the build context carries them


def test_docker_compose_validates_the_file():
    docker = shutil.which("docker")
    if docker is None:
        pytest.skip("no docker CLI")
    probe = subprocess.run([docker, "compose", "version"], capture_output=True, text=True, timeout=30, check=False)
    if probe.returncode != 0:
        pytest.skip(f"the docker CLI has no compose: {probe.stderr.strip().splitlines()[:1]}")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COMPOSE_", "GENU_", "POSTGRES_"))}
    refused = subprocess.run(
        [docker, "compose", "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True, timeout=60, env=env
    )
    assert refused.returncode != 0 and "POSTGRES_PASSWORD" in refused.stderr, refused
    env |= SECRETS
    res = subprocess.run(
        [docker, "compose", "-f", str(COMPOSE), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env=env,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
