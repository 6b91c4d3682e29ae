"""The ``genu`` command line: one entry point, lazy subcommands.

Contract for every subcommand: on bad input, exit code 2 and one sentence on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one sentence, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: {message.rstrip('.')}.\n")
        raise SystemExit(EXIT_USAGE)


def _finite(label: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{label} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise UsageError(f"{label} must be a finite number, got {text!r}")
    return v


def _numbers(labels: Sequence[str], values: Sequence[str]) -> list[float]:
    if len(values) != len(labels):
        raise UsageError(f"expected {len(labels)} numbers ({' '.join(labels)}), got {len(values)}")
    return [_finite(k, v) for k, v in zip(labels, values, strict=True)]


def _json_float(v: float) -> float | None:
    return v if math.isfinite(v) else None


POSE_LABELS = ("XM", "ZM", "THETA", "PSI")
LENGTH_LABELS = ("Q13", "Q23", "Q33", "Q42")


def cmd_pose(args: argparse.Namespace) -> int:
    from controlcore.kinematics import check_pose, evaluate_pose, limit_violations

    y = _numbers(POSE_LABELS, args.values)
    try:
        check_pose(y)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    ind = evaluate_pose(y)
    violations = limit_violations(y)
    pair = [ind.pair[0] + 1, ind.pair[1] + 1]
    if args.json:
        out = {
            "y": y,
            "q": ind.q.tolist(),
            "omega_deg": [_json_float(v) for v in ind.omega_deg.tolist()],
            "omega_min_deg": ind.omega_min_deg,
            "pair": pair,
            "det_jd": ind.det_jd,
            "within_limits": not violations,
            "violations": violations,
        }
        print(json.dumps(out))
        return 0
    labels = ("12", "13", "14", "23", "24", "34")
    print(f"pose       xm {y[0]:.6f} m   zm {y[1]:.6f} m   theta {y[2]:.6f} rad   psi {y[3]:.6f} rad")
    names = ("q13", "q23", "q33", "q42")
    print("lengths    " + "   ".join(f"{n} {v:.6f} m" for n, v in zip(names, ind.q, strict=True)))
    print("Omega_ij   " + "   ".join(f"{k} {v:7.3f}" for k, v in zip(labels, ind.omega_deg, strict=True)) + "  deg")
    print(f"Omega_min  {ind.omega_min_deg:.3f} deg, limbs {pair[0]} and {pair[1]}")
    print(f"det J_D    {ind.det_jd:+.6f}")
    if violations:
        print("limits     OUTSIDE: " + "; ".join(violations))
    else:
        print("limits     within actuator and joint limits")
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    from controlcore.kinematics import LAB_START_POSE, FKError, forward_kinematics

    q = _numbers(LENGTH_LABELS, args.values)
    if any(v <= 0.0 for v in q):
        raise UsageError("actuator lengths must be positive, in m")
    guess = _numbers(POSE_LABELS, args.guess) if args.guess is not None else list(LAB_START_POSE)
    try:
        res = forward_kinematics(q, guess)
    except FKError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps({"y": res.y.tolist(), "iterations": res.iterations, "det_jd": res.det_jd}))
        return 0
    y = res.y
    print(f"pose       xm {y[0]:.9f} m   zm {y[1]:.9f} m   theta {y[2]:.9f} rad   psi {y[3]:.9f} rad")
    print(f"iterations {res.iterations}")
    print(f"det J_D    {res.det_jd:+.6f}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from controlcore.demo import run_demo
    from controlcore.profiles import TableError, validate_profile
    from controlcore.tables import lab_table, read_table
    from drivers.sim.driver import SimRobot
    from drivers.sim.patient import PatientSpec

    if not (args.speed >= 0.0 and math.isfinite(args.speed)):
        raise UsageError("--speed must be a non-negative number (0 runs as fast as possible)")
    if args.duration is not None and not (args.duration > 0.0 and math.isfinite(args.duration)):
        raise UsageError("--duration must be a positive number of seconds")
    try:
        profile = read_table(args.profile) if args.profile else lab_table("T1")
    except TableError as exc:
        raise UsageError(str(exc)) from None
    name = args.profile or "the lab's T1 exercise (ref_cart_TRR15_CF1_VS1)"
    if args.duration is not None:
        profile = profile[: max(1, round(args.duration / 0.01))]
    try:
        validate_profile(profile)
    except ValueError as exc:
        raise UsageError(f"the profile's {exc}") from None
    robot = SimRobot(profile[0], PatientSpec.relaxed_leg(), seed=args.seed)
    return run_demo(robot, lambda: robot.time_s, robot.advance, profile, name, speed=args.speed)


class _Progress:
    """A progress bar on stderr while a simulation runs, only when stderr is a terminal."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self._last = -1

    def __call__(self, k: int, total: int) -> None:
        if not self.tty:
            return
        pct = (k + 1) * 100 // total
        if pct != self._last:
            self._last = pct
            bar = "#" * (pct // 4) + "." * (25 - pct // 4)
            sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}%  {(k + 1) * 0.01:7.2f} s")
            if k + 1 == total:
                sys.stderr.write("\n")
            sys.stderr.flush()

    def close(self) -> None:
        if self.tty and self._last < 100:
            sys.stderr.write("\n")


def _run_simulation(profile, force, patient, evader: bool, out: str, seed: int, title: str, dt_s: float) -> int:
    from pathlib import Path

    from controlcore.controller import Controller, ControllerConfig
    from controlcore.experiment import metrics, run, write_outputs
    from drivers.sim.driver import SimRobot

    config = ControllerConfig.build(dt_s=dt_s, evader_enabled=evader, sing_pin_enabled=evader)
    try:
        controller = Controller(profile, force, config)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    robot = SimRobot(profile[0], patient, seed=seed)
    progress = _Progress(title)
    trace = run(robot, controller, lambda: robot.time_s, robot.advance, on_tick=progress)
    progress.close()
    result = metrics(trace, dt_s)
    result["experiment"] = title
    result["evader"] = evader
    result["seed"] = seed
    out_dir = Path(out)
    try:
        write_outputs(trace, result, out_dir, title)
    except OSError as exc:
        raise UsageError(f"cannot write to {out_dir}: {exc.strerror}") from None
    state = f"DIVERGED ({result['diverged_reason']})" if result["diverged"] else "stable"
    window = result["evader_active_s"]
    print(
        f"{title}: {state}; Omega_min lowest {result['omega_min_deg_min']:.3f} deg, |det J_D| lowest "
        f"{result['det_jd_min']:.4f}; evader engaged "
        + (
            f"{window[0]:.2f}-{window[1]:.2f} s on limbs {result['limbs']} with d = {result['directions']}"
            if window
            else "never"
        )
        + f"; {result['ticks']} ticks at {result['realtime_factor']:.1f}x real time; wrote {out_dir}/"
    )
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from controlcore.tables import lab_table
    from drivers.sim.patient import PatientSpec

    if args.name == "T1":
        profile, force, patient = lab_table("T1"), None, PatientSpec()
    else:
        profile, force = lab_table("T2"), lab_table("T2_force")
        patient = PatientSpec.psi_push(peak_nm=20.0, start_s=5.0, ramp_s=60.0)
    title = f"{args.name} evader {args.evader}"
    return _run_simulation(profile, force, patient, args.evader == "on", args.out, args.seed, title, 0.01)


def cmd_simulate(args: argparse.Namespace) -> int:
    from controlcore.profiles import FORCE_COLUMNS, TableError, validate_profile
    from controlcore.tables import read_table
    from drivers.sim.patient import PatientSpec

    dt = 0.01 if args.dt is None else args.dt
    if not (dt > 0.0 and math.isfinite(dt)):
        raise UsageError("--dt must be a positive period in s")
    try:
        profile = read_table(args.profile, dt_s=dt)
        force = None
        if args.force:
            force = read_table(args.force, FORCE_COLUMNS, dt_s=dt)
            if len(force) != len(profile):
                raise TableError(f"{args.force} has {len(force)} rows where the profile has {len(profile)}")
    except TableError as exc:
        raise UsageError(str(exc)) from None
    try:
        validate_profile(profile, within_limits=True)
    except ValueError as exc:
        raise UsageError(f"{args.profile} {exc}") from None
    try:
        patient = PatientSpec.parse(args.patient)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    title = f"simulate {args.profile} evader {args.evader}"
    return _run_simulation(profile, force, patient, args.evader == "on", args.out, args.seed, title, dt)


def cmd_core(args: argparse.Namespace) -> int:
    import signal
    import threading
    from pathlib import Path

    from controlcore.kinematics import LAB_START_POSE, check_pose
    from controlcore.service import CoreService, ServiceConfig, zenoh_config

    try:
        config = ServiceConfig(robot=args.robot, log_dir=Path(args.log_dir))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise UsageError(f"no such Zenoh config file: {args.zenoh_config}")
    _check_zenoh_files(_zenoh_credentials(args), args.zenoh_users)
    try:
        zcfg = zenoh_config(
            mode=args.mode,
            listen=args.listen or (None if args.mode == "client" else ["tcp/127.0.0.1:7447"]),
            connect=args.connect,
            file=Path(args.zenoh_config) if args.zenoh_config else None,
            users=Path(args.zenoh_users) if args.zenoh_users else None,
            robot=args.robot,
            credentials=_zenoh_credentials(args),
        )
    except Exception as exc:  # zenoh raises its own error types for bad configs
        raise UsageError(f"bad Zenoh configuration: {exc}") from None
    if args.driver == "sim":
        from drivers.sim.driver import SimRobot
        from drivers.sim.patient import PatientSpec

        y0 = _numbers(POSE_LABELS, args.start_pose) if args.start_pose else list(LAB_START_POSE)
        try:
            check_pose(y0)
            patient = PatientSpec.parse(args.patient)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        sim = SimRobot(y0, patient, seed=args.seed)
        service = CoreService(sim, config, zcfg, advance=sim.advance, clock=lambda: sim.time_s)
    else:
        from drivers.lab import lab_robot

        if args.mocap_server is None or args.ft_address is None:
            raise UsageError("the lab driver needs --mocap-server and --ft-address (and --mocap-body)")
        try:
            lab = lab_robot(args.mocap_server, args.mocap_body, args.ft_address)
        except (ValueError, OSError) as exc:
            raise UsageError(f"cannot connect the lab driver: {exc}") from None
        service = CoreService(lab, config, zcfg)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        service.start()
    except Exception as exc:  # e.g. the listen port is taken
        raise UsageError(f"cannot start the core: {exc}") from None
    access = f"clinic identities of {args.zenoh_users} only" if args.zenoh_users else "no Zenoh authentication"
    print(
        f"genu core: robot {args.robot} ({args.driver}) on Zenoh keys genu/{args.robot}/**, logs in {args.log_dir}"
        f" ({access})",
        flush=True,
    )
    try:
        stop.wait()
    finally:
        service.close()
    print(f"genu core: stopped after {service.stats['ticks']} ticks, {service.stats['missed']} missed", flush=True)
    return 0


def _backend_settings():
    from pydantic import ValidationError

    from backend.config import Settings

    try:
        return Settings()
    except ValidationError as exc:
        err = exc.errors()[0]
        field = "GENU_" + "_".join(str(p) for p in err["loc"]).upper()
        raise UsageError(f"{field}: {err['msg'].removeprefix('Value error, ')}") from None


def _redacted(url: str) -> str:
    from sqlalchemy import make_url

    return make_url(url).render_as_string(hide_password=True)


def _migrate(database_url: str) -> None:
    from sqlalchemy.exc import SQLAlchemyError

    from backend.migrate import upgrade_to_head

    try:
        upgrade_to_head(database_url)
    except (SQLAlchemyError, OSError) as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        raise UsageError(f"cannot open the database {_redacted(database_url)}: {reason}") from None


def _check_port_free(host: str, port: int) -> None:
    """A taken port is the user's to fix (exit 2), found before the migrations run."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UsageError(f"--host {host!r} is not an address of this machine: {exc.strerror}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror}") from None


def cmd_api(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port must be between 1 and 65535, got {args.port}")
    _check_port_free(args.host, args.port)
    settings = _backend_settings()
    if args.zenoh_credentials:
        settings = settings.model_copy(update={"zenoh_credentials": args.zenoh_credentials})
    _check_zenoh_files(settings.zenoh_credentials)
    _migrate(settings.database_url)
    import uvicorn

    from backend.main import create_app

    print(f"genu api: http://{args.host}:{args.port} on {_redacted(settings.database_url)}", flush=True)
    app = create_app(settings)
    # What is loaded by now (the modules, the app, its schemas: some 130,000 objects) lives as long as the
    # process: freezing it keeps it out of every later full collection, each of which otherwise scanned it
    # all, stalling every request in flight (110-300 ms on the 2-core VM, 10-20 ms once frozen).
    gc.collect()
    gc.freeze()
    # open live streams (the dashboard's SSE) would hold a shutdown forever: give them 3 s. uvloop and
    # httptools (uvicorn's C event loop and HTTP parser) took a quarter off the server's CPU time for a
    # request that needs no database (GET /auth/me: 0.97 -> 0.72 ms), against asyncio's loop and h11.
    uvicorn.run(
        app,
        host=args.host,
        port=args.port,
        loop="uvloop",
        http="httptools",
        log_level="info",
        timeout_graceful_shutdown=3,
    )
    return 0


def _zenoh_credentials(args: argparse.Namespace):
    """--zenoh-credentials, else GENU_ZENOH_CREDENTIALS, else None (no authentication)."""
    import os
    from pathlib import Path

    path = args.zenoh_credentials or os.environ.get("GENU_ZENOH_CREDENTIALS") or None
    return Path(path) if path else None


def _check_zenoh_files(credentials, users=None) -> None:
    """A credentials file that is not one user:password line, or a users file that is missing: exit 2."""
    from pathlib import Path

    from controlcore.zenoh_access import Credential, CredentialError

    try:
        if credentials is not None:
            Credential.read(Path(credentials))
        if users is not None and not Path(users).is_file():
            raise CredentialError(f"no Zenoh users file at {users}")
    except CredentialError as exc:
        raise UsageError(str(exc)) from None


def _zenoh_client_side(args: argparse.Namespace):
    from controlcore.service import zenoh_config

    _check_zenoh_files(_zenoh_credentials(args))
    try:
        return zenoh_config(
            mode=args.mode, connect=args.connect or ["tcp/127.0.0.1:7447"], credentials=_zenoh_credentials(args)
        )
    except Exception as exc:  # zenoh raises its own error types for bad endpoints
        raise UsageError(f"bad Zenoh configuration: {exc}") from None


def cmd_viewer(args: argparse.Namespace) -> int:
    from controlcore.wire import WireError, keys

    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port must be between 1 and 65535, got {args.port}")
    try:
        keys(args.robot)
    except WireError as exc:
        raise UsageError(str(exc)) from None
    zcfg = _zenoh_client_side(args)
    from web.viewer import serve

    try:
        return serve(args.robot, args.host, args.port, zcfg)
    except OSError as exc:
        raise UsageError(f"cannot serve the viewer on {args.host}:{args.port}: {exc.strerror or exc}") from None


ESTOP_TIMEOUT_S = 3.0


def cmd_estop(args: argparse.Namespace) -> int:
    """E-stop one robot straight at its core (no API): exit 0 once the core confirms, 1 when it cannot."""
    import time
    from pathlib import Path

    import zenoh

    from controlcore import wire
    from controlcore.zenoh_access import authenticate

    try:
        key = f"{wire.keys(args.robot)['cmd']}/estop"
    except wire.WireError as exc:
        raise UsageError(str(exc)) from None
    if not (math.isfinite(args.timeout) and 0.1 <= args.timeout <= 60.0):
        raise UsageError("--timeout must be between 0.1 and 60 s")
    creds = _zenoh_credentials(args)
    if creds is None:
        from backend.config import default_data_dir

        bedside = default_data_dir() / "zenoh" / "bedside"  # genu up's, when it has run on this machine
        creds = bedside if bedside.is_file() else None
    _check_zenoh_files(creds)
    endpoints = args.connect or ["tcp/127.0.0.1:7447"]
    try:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
        if creds is not None:
            authenticate(cfg, Path(creds))
    except Exception as exc:  # zenoh raises its own error types for bad endpoints
        raise UsageError(f"bad Zenoh configuration: {exc}") from None
    where = f"robot {args.robot}'s core at {', '.join(endpoints)}"
    deadline = time.monotonic() + args.timeout
    try:
        z = zenoh.open(cfg)
    except Exception:  # nothing listens there, or it refused these credentials
        sys.stderr.write(
            f"genu estop: cannot reach {where}: no connection (is it running, are these the clinic's credentials?).\n"
        )
        return 1
    try:
        reason = "no reply (the core is down, or it refuses this identity)"
        while (left := deadline - time.monotonic()) > 0:
            for r in z.get(key, timeout=left):
                if r.ok is None:
                    continue
                try:
                    rep = wire.decode(r.ok.payload.to_bytes())
                except wire.WireError as exc:
                    reason = f"an unreadable reply ({exc})"
                    continue
                if rep.get("ok") and rep.get("estop"):
                    print(f"genu estop: robot {args.robot} braked, state {rep.get('state')}", flush=True)
                    return 0
                sys.stderr.write(f"genu estop: {where} did not confirm the e-stop: {rep.get('reason')}.\n")
                return 1
            time.sleep(0.05)
    finally:
        z.close()
    sys.stderr.write(f"genu estop: {where} did not confirm the e-stop within {args.timeout:g} s: {reason}.\n")
    return 1


def cmd_router(args: argparse.Namespace) -> int:
    import signal
    import threading

    import zenoh

    listen = args.listen or ["tcp/127.0.0.1:7447"]
    try:
        # built here rather than with controlcore.service.zenoh_config: the router must restart fast,
        # without importing numpy and the controller
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"router"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
        if args.zenoh_users is not None:
            from controlcore.zenoh_access import CredentialError, protect

            try:
                protect(cfg, args.zenoh_users, router=True)
            except CredentialError as exc:
                raise UsageError(str(exc)) from None
        session = zenoh.open(cfg)
    except Exception as exc:  # a taken port or a bad endpoint
        raise UsageError(f"cannot start the Zenoh router on {', '.join(listen)}: {exc}") from None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"genu router: listening on {', '.join(listen)}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def cmd_zenoh_credentials(args: argparse.Namespace) -> int:
    from pathlib import Path

    from controlcore.zenoh_access import CLIENT_IDENTITIES, CredentialError, ensure_credentials

    identities = (*CLIENT_IDENTITIES, "core") if args.core else CLIENT_IDENTITIES
    try:
        folder = ensure_credentials(Path(args.folder), identities)
    except CredentialError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot write the credentials in {args.folder}: {exc.strerror}") from None
    names = ", ".join(sorted(p.name for p in folder.iterdir()))
    print(f"genu zenoh-credentials: {folder} (mode 700) holds {names} (mode 600)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parent / "bench" / "report.py"
    if not script.is_file():
        raise UsageError(f"no benchmark suite at {script.parent} (genu bench runs from a source checkout)")
    extra = ["--quick"] if args.quick else []
    return subprocess.call([sys.executable, str(script), "--out", args.out, *extra])


def cmd_up(args: argparse.Namespace) -> int:
    from genu_up import UpConfig, up

    for name in ("port", "viewer_port"):
        v = getattr(args, name)
        if not 1 <= v <= 65535:
            raise UsageError(f"--{name.replace('_', '-')} must be between 1 and 65535, got {v}")
    from controlcore.wire import WireError, keys

    try:
        keys(args.robot)
    except WireError as exc:
        raise UsageError(str(exc)) from None
    if not args.zenoh.startswith(("tcp/", "udp/")):
        raise UsageError(f"--zenoh must be a Zenoh endpoint such as tcp/127.0.0.1:7447, got {args.zenoh!r}")
    settings = _backend_settings()
    _migrate(settings.database_url)
    cfg = UpConfig(
        settings=settings,
        host=args.host,
        port=args.port,
        viewer_port=args.viewer_port,
        robot=args.robot,
        zenoh_endpoint=args.zenoh,
    )
    return up(cfg)


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    import getpass

    try:
        first = getpass.getpass("Password: ")
        second = getpass.getpass("Password (again): ")
    except EOFError:
        raise UsageError("no password given (use --password-stdin to pipe one)") from None
    if first != second:
        raise UsageError("the two passwords differ")
    return first


def cmd_admin_create_user(args: argparse.Namespace) -> int:
    import re

    from backend.crud.errors import Conflict
    from backend.crud.users import create_user
    from backend.password_policy import problem
    from db.engine import make_engine, make_sessionmaker
    from db.models import ROLES

    if args.role not in ROLES:
        raise UsageError(f"--role must be one of {', '.join(ROLES)}, got {args.role!r}")
    if not re.fullmatch(r"[A-Za-z0-9._@-]{1,64}", args.name):
        raise UsageError(f"NAME must be 1 to 64 letters, digits or . _ @ -, got {args.name!r}")
    password = _read_password(args.password_stdin)
    if not password:
        raise UsageError("the password must not be empty")
    if broken := problem(password):
        raise UsageError(f"the password {broken}")
    settings = _backend_settings()
    _migrate(settings.database_url)
    engine = make_engine(settings.database_url)
    try:
        with make_sessionmaker(engine)() as session:
            user = create_user(session, None, args.name, args.role, password)
    except Conflict:
        raise UsageError(f"a user named {args.name!r} already exists") from None
    finally:
        engine.dispose()
    print(f"genu admin: created {user.role} {user.name!r} (id {user.id}) in {_redacted(settings.database_url)}")
    return 0


def _credentials_flag(p: argparse.ArgumentParser, whose: str) -> None:
    p.add_argument(
        "--zenoh-credentials",
        metavar="FILE",
        help=f"a user:password file to authenticate with ({whose}; or GENU_ZENOH_CREDENTIALS)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="genu", description="genu: knee-rehabilitation robot control core and clinic service")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("pose", help="kinematics and singularity indices at a pose")
    p.add_argument("values", nargs="*", metavar="XM ZM THETA PSI", help="pose in m, m, rad, rad")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object")
    p.set_defaults(func=cmd_pose)

    p = sub.add_parser("fk", help="forward kinematics: pose from the four actuator lengths")
    p.add_argument("values", nargs="*", metavar="Q13 Q23 Q33 Q42", help="lengths in m")
    p.add_argument("--guess", nargs=4, metavar=("XM", "ZM", "THETA", "PSI"), help="initial pose (m, m, rad, rad)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object")
    p.set_defaults(func=cmd_fk)

    p = sub.add_parser("demo", help="the simulated robot running an exercise, printing live indices")
    p.add_argument("--profile", help="position table (lab text format or CSV); default: the lab's T1")
    p.add_argument("--speed", type=float, default=1.0, help="times real time; 0 = as fast as possible")
    p.add_argument("--duration", type=float, help="stop after this many seconds of exercise")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors' noise")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("experiment", help="reproduce the paper's T1 or T2 on the simulated robot")
    p.add_argument("name", choices=("T1", "T2"), help="T1: the lab's singular trajectory; T2: a static pose pushed")
    p.add_argument("--evader", choices=("on", "off"), default="on", help="off also disables sing_pin")
    p.add_argument("--out", required=True, help="output folder: metrics.json, trace.csv, fig*.png")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors' noise")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("simulate", help="rehearse any exercise table on the simulated robot")
    p.add_argument("profile", help="position table: lab text format or CSV with a header")
    p.add_argument("--force", help="force reference table (f_xm f_zm m_theta m_psi), same rows")
    p.add_argument("--patient", default="leg", help="none | leg | push:DOF=PEAK@START-END, comma-separated")
    p.add_argument("--evader", choices=("on", "off"), default="on")
    p.add_argument("--dt", type=float, help="the table's period in s (default 0.01)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("core", help="the control core: one robot, a 100 Hz loop and its Zenoh API")
    p.add_argument("--robot", default="genu1", help="robot id: the Zenoh keys are genu/<robot>/...")
    p.add_argument("--driver", choices=("sim", "lab"), default="sim", help="sim (default) or the lab's hardware")
    p.add_argument("--zenoh-config", help="a Zenoh JSON5 config file (overrides --mode/--listen/--connect)")
    p.add_argument("--mode", choices=("peer", "client"), default="peer", help="Zenoh mode (client: via a router)")
    p.add_argument("--listen", action="append", help="Zenoh listen endpoint (default tcp/127.0.0.1:7447 in peer)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to, e.g. tcp/router:7447")
    p.add_argument("--log-dir", default="genu-logs", help="folder of the session logs (flight recorder)")
    p.add_argument("--start-pose", nargs=4, metavar=("XM", "ZM", "THETA", "PSI"), help="sim: the initial pose")
    p.add_argument("--patient", default="leg", help="sim: none | leg | push:DOF=PEAK@START-END, comma-separated")
    p.add_argument("--seed", type=int, default=0, help="sim: the sensors' noise seed")
    p.add_argument("--mocap-server", help="lab: the Motive host's IPv4 address (NatNet)")
    p.add_argument("--mocap-body", type=int, default=1, help="lab: the platform's rigid-body id in Motive")
    p.add_argument("--ft-address", help="lab: the Net F/T box's IPv4 address (RDT, UDP 49152)")
    p.add_argument(
        "--zenoh-users",
        metavar="FILE",
        help="a listening core: admit only the user:password pairs of FILE, under the clinic's access rules",
    )
    _credentials_flag(p, "a core that connects to a router, as the core identity")
    p.set_defaults(func=cmd_core)

    p = sub.add_parser("api", help="the clinic service: REST API (FastAPI under uvicorn), migrations at start")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=8000, help="TCP port")
    _credentials_flag(p, "the backend identity")
    p.set_defaults(func=cmd_api)

    p = sub.add_parser("viewer", help="the live 3D view of one robot (viser), fed by its core's state over Zenoh")
    p.add_argument("--robot", default="genu1", help="robot id: subscribes to genu/<robot>/state")
    p.add_argument("--host", default="127.0.0.1", help="address to serve the 3D view on")
    p.add_argument("--port", type=int, default=8080, help="TCP port of the 3D view")
    p.add_argument("--mode", choices=("peer", "client"), default="peer", help="Zenoh mode (client: via a router)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447, the core)")
    _credentials_flag(p, "the viewer identity")
    p.set_defaults(func=cmd_viewer)

    p = sub.add_parser("estop", help="e-stop a robot at the bedside: straight to its core over Zenoh, no API needed")
    p.add_argument("--robot", default="genu1", help="robot id (the keys genu/<robot>/...)")
    p.add_argument(
        "--connect", action="append", help="the core's (or router's) Zenoh endpoint (default tcp/127.0.0.1:7447)"
    )
    p.add_argument("--timeout", type=float, default=ESTOP_TIMEOUT_S, help="give up after this many s (exit 1)")
    _credentials_flag(p, "the bedside identity; default genu up's, in its data directory")
    p.set_defaults(func=cmd_estop)

    p = sub.add_parser("router", help="a Zenoh router for the multi-host topology (cores and API in client mode)")
    p.add_argument("--listen", action="append", help="endpoint to listen on (default tcp/127.0.0.1:7447)")
    p.add_argument(
        "--zenoh-users",
        metavar="FILE",
        help="admit only the user:password pairs of FILE, under the clinic's access rules for every robot",
    )
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("zenoh-credentials", help="create the clinic's Zenoh credentials (kept if they exist)")
    p.add_argument("folder", metavar="DIR", help="folder of the credentials: users (for the listener), one file each")
    p.add_argument("--core", action="store_true", help="also the core identity, for cores that are a router's clients")
    p.set_defaults(func=cmd_zenoh_credentials)

    p = sub.add_parser("up", help="everything on this machine: simulated core, API with the dashboard, 3D view")
    p.add_argument("--host", default="127.0.0.1", help="address of the dashboard and the 3D view")
    p.add_argument("--port", type=int, default=8000, help="TCP port of the dashboard and API")
    p.add_argument("--viewer-port", type=int, default=8080, help="TCP port of the 3D view")
    p.add_argument("--robot", default="genu1", help="the simulated robot's id")
    p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", help="the core's Zenoh endpoint (loopback)")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("bench", help="every benchmark side by side with its peer: a markdown report and plots")
    p.add_argument("--out", default="bench/report", help="output folder of report.md and the plots")
    p.add_argument("--quick", action="store_true", help="short runs (minutes instead of tens of minutes)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("admin", help="administration of the clinic database (GENU_DATABASE_URL)")
    admin = p.add_subparsers(dest="admin_command", required=True, parser_class=_Parser)
    p = admin.add_parser("create-user", help="create an account (e.g. the first admin); migrates first")
    p.add_argument("name", metavar="NAME", help="login name")
    p.add_argument("--role", required=True, help="admin | therapist | viewer")
    p.add_argument("--password-stdin", action="store_true", help="read the password from stdin's first line")
    p.set_defaults(func=cmd_admin_create_user)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as exc:
        sys.stderr.write(f"genu {args.command}: {exc}.\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
