"""``fplir-companion tune``: search ``improved``'s vehicle profile for an airframe.

A seeded gradient-free search (optuna's TPE sampler) over some knobs of the profile
(``sim.tuning.KNOBS``), flown on the chosen model over a set of paths and speeds and scored by
``sim.tuning`` (the worst corner against ArduCopter's AUTO, or against a corner target, with
path time bounded by the reference's). Bounded by ``--trials`` and ``--budget-min``; the study
is kept in ``--study FILE`` (optuna's journal file), so a second run with the same file goes on
from where the first stopped. It writes the best profile as a profile file
(``files.profilefile``) that ``[guidance] profile`` names, and prints the default profile's
figures beside the tuned one's. optuna is imported here only, inside the command: the rest of
the command line and the service never load it (a layer contract in pyproject.toml).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from fplir_companion.cli.argtypes import checked_air
from fplir_companion.errors import ConfigError, LinkError, MissionError

#: The study's name inside its file (one study per file).
STUDY_NAME = "tune"


def add_tune_parser(sub: Any) -> None:
    """The ``tune`` subcommand."""
    p = sub.add_parser("tune", help="search improved's vehicle profile and write a profile file")
    p.add_argument("--path", required=True, help="path files, comma-separated (FILE[,FILE...])")
    p.add_argument("--speeds", required=True, help="cruise speeds, m/s, comma-separated")
    p.add_argument(
        "--model",
        choices=("kinematic", "sitl", "ardupilot"),
        default="kinematic",
        help="kinematic (default), sitl (fplir-sitl) or ardupilot (ArduCopter SITL named by "
        "ARDUCOPTER_BIN, scored against its own AUTO)",
    )
    p.add_argument(
        "--physics",
        choices=("fplir", "hexa"),
        default=None,
        help="what ArduCopter flies (--model ardupilot): fplir (default) or hexa",
    )
    p.add_argument(
        "--wind",
        metavar="N,E,D",
        help="steady wind, m/s NED (every model, AUTO too; default 0,0,0); a negative north needs the "
        "= form: --wind=-5,0,0",
    )
    p.add_argument(
        "--gust",
        metavar="SIGMA",
        help="gust intensity, m/s (Dryden, horizontal standard deviation; every model)",
    )
    p.add_argument("--trials", default="20", help="trials in this run (default 20, at least 1)")
    p.add_argument("--budget-min", help="stop starting trials after this many minutes of wall time")
    p.add_argument("--study", help="journal file keeping the study: a second run with it goes on")
    p.add_argument("--seed", default="0", help="seed of the sampler and of the gusts (default 0)")
    p.add_argument(
        "--knobs",
        help="knobs to search, comma-separated GuidanceParams fields (default: the hand-tuned "
        "ones; every knob and its range: docs/tuning.md)",
    )
    p.add_argument(
        "--corner-target-m",
        default="0.05",
        help="corner every case aims at, m (kinematic and sitl; default 0.05)",
    )
    p.add_argument(
        "--time-ratio",
        default="1.0",
        help="path time allowed over the reference's: AUTO's, else the default profile's "
        "(default 1.0)",
    )
    p.add_argument(
        "--start",
        metavar="NAME|FILE",
        help="a profile (a name from config/profiles/, or a FILE.toml) flown as the first trial "
        "of this run, so the search starts from what is known",
    )
    p.add_argument("--speedup", default="10", help="SITL speed-up (default 10)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the simulator holds its physics after each position until the service's setpoint "
        "is back (--model sitl, or ardupilot with --physics fplir), so a loaded host flies as "
        "an idle one",
    )
    p.add_argument("--out", required=True, help="the profile file to write (PROFILE.toml)")
    p.set_defaults(func=cmd_tune)


def _number(text: str, option: str, low: float, high: float = math.inf) -> float:
    """A finite number in [low, high], else a one-line ``ConfigError`` naming ``option``."""
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(option, "", f"not a number: {text!r}") from None
    if not (math.isfinite(v) and low <= v <= high):
        bound = f"from {low:g} to {high:g}" if math.isfinite(high) else f">= {low:g}"
        raise ConfigError(option, "", f"must be a finite number {bound}, got {text!r}")
    return v


def _whole(text: str, option: str, low: int) -> int:
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(option, "", f"not a whole number: {text!r}") from None
    if n < low:
        raise ConfigError(option, "", f"must be a whole number >= {low}, got {text!r}")
    return n


def _list(text: str, option: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise ConfigError(option, "", "nothing given")
    return items


def _ardupilot(args: argparse.Namespace, speedup: float, air: Any) -> Any:
    """``flights.ArduPilotSitl`` for ``--model ardupilot`` (as ``compare``'s), else None."""
    if args.model != "ardupilot":
        if args.physics is not None:
            raise ConfigError("--physics", "", "use it with --model ardupilot")
        return None
    from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
    from fplir_companion.sim.flights import ArduPilotSitl

    found = arducopter_from_env()
    if found is None:
        raise ConfigError(ARDUCOPTER_BIN_ENV, "", "not set: point it at an ArduCopter SITL binary")
    binary, defaults = found
    return ArduPilotSitl(
        binary,
        tuple(defaults),
        speedup=speedup,
        physics=args.physics or "fplir",
        wind_ned_m_s=air.wind_ned_m_s,
        gust_m_s=air.gust_m_s,
        lockstep=args.lockstep,
    )


def _air(args: argparse.Namespace, seed: int) -> Any:
    """The air of every flight, on every model (AUTO's too): ``--wind`` and ``--gust`` as
    ``compare`` reads them, refused (one line) beyond the built-in ``safety.max_wind_m_s``."""
    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.sim.tuning import Air

    cfg = CompanionConfig()
    wind, gust = checked_air(args.wind, args.gust, cfg.safety, cfg.source)
    return Air(wind, gust, seed)


def _setup(
    args: argparse.Namespace, cases: list[Any], knobs: Any, air: Any, scoring: Any
) -> dict[str, Any]:
    """What a study was made for: a resumed study must be the same search (``lockstep`` only
    when on, so a study made before the option existed resumes without it)."""
    setup = {
        "model": args.model,
        "physics": args.physics or ("fplir" if args.model == "ardupilot" else ""),
        "cases": [[c.path.name, c.speed_m_s] for c in cases],
        "knobs": [k.name for k in knobs],
        "wind_ned_m_s": list(air.wind_ned_m_s),
        "gust_m_s": air.gust_m_s,
        "scoring": asdict(scoring),
    }
    if args.lockstep:
        setup["lockstep"] = True
    return setup


def cmd_tune(args: argparse.Namespace) -> int:
    from fplir_companion.files.pathimport import load_any_path
    from fplir_companion.sim.tuning import Case, Flyer, Scoring, check_cases, knobs_for

    trials = _whole(args.trials, "--trials", 1)
    seed = _whole(args.seed, "--seed", 0)
    budget_s = (
        None if args.budget_min is None else 60.0 * _number(args.budget_min, "--budget-min", 1e-3)
    )
    speedup = _number(args.speedup, "--speedup", 0.1, 1000.0)
    knobs = knobs_for(None if args.knobs is None else _list(args.knobs, "--knobs"), args.model)
    speeds = [_number(v, "--speeds", 1e-3, 10.0) for v in _list(args.speeds, "--speeds")]
    target = _number(args.corner_target_m, "--corner-target-m", 1e-4, 10.0)
    ratio = _number(args.time_ratio, "--time-ratio", 0.1, 10.0)
    air = _air(args, seed)
    out = Path(args.out)
    if out.suffix != ".toml":
        raise ConfigError("--out", "", f"{args.out!r}: a profile file ends in .toml")
    for option, file in (("--out", out), ("--study", args.study)):
        if file is not None and not Path(file).resolve().parent.is_dir():
            raise ConfigError(option, "", f"{file}: no such folder")
    files = _list(args.path, "--path")
    cases = [Case(load_any_path(f), f, v) for f in files for v in speeds]
    check_cases(cases)
    if args.lockstep and args.model == "kinematic":
        raise ConfigError(
            "--lockstep", "", "the kinematic model has no simulator to hold: use --model sitl"
        )
    sitl = _ardupilot(args, speedup, air)
    scoring = Scoring(None if args.model == "ardupilot" else target, ratio)
    flyer = Flyer(
        args.model,
        "ardupilot" if args.model == "ardupilot" else "builtin",
        air,
        speedup,
        sitl,
        lockstep=args.lockstep,
    )
    setup = _setup(args, cases, knobs, air, scoring)

    try:
        import optuna  # only here: the search's library is the ground's alone
    except ImportError:
        raise ConfigError("tune", "", "needs optuna: install the tune extra (.[tune])") from None
    # Its per-trial log (a traceback for a failed trial) is not for the user: tune says it.
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = _study(optuna, args.study, setup, seed)
    before = len(study.trials)
    if args.start is not None:
        study.enqueue_trial(_start(args.start, knobs, flyer, cases[0]), skip_if_exists=True)
    if args.study is not None:
        print(f"study {args.study}: {before} trials so far", flush=True)
    from fplir_companion.cli.search import Search

    search = Search(flyer, cases, knobs, scoring)
    try:
        search.fly_references(print)
        _optimise(optuna, study, search, trials, budget_s, args)
    except KeyboardInterrupt:
        # The flight under way has stopped its simulator; the trials done are in the study.
        kept = f"; the trials done are kept in {args.study}" if args.study else ""
        print(f"tune: interrupted, no profile written{kept}", flush=True)
        return 130
    return search.finish(study, out, setup, seed, before)


def _start(value: str, knobs: Any, flyer: Any, case: Any) -> dict[str, Any]:
    """``--start``: the profile's values of the searched knobs (``sim.tuning.start_point``)."""
    from fplir_companion.files.pathfile import config_dir
    from fplir_companion.files.profilefile import load_profile, resolve_profile
    from fplir_companion.sim.tuning import start_point

    if value.endswith(".toml"):
        if not Path(value).is_file():
            raise ConfigError("--start", "", f"{value}: no such profile file")
        values = load_profile(value)
    else:
        values = resolve_profile(value, config_dir(), "--start")
    return start_point(knobs, values, flyer.params(case, {}))


def _study(optuna: Any, file: str | None, setup: dict[str, Any], seed: int) -> Any:
    """The study: new, or the one kept in ``file`` (its sampler seeded with the seed and the
    trials it has, so a resumed run does not draw the first run's points again)."""
    storage: Any = None
    if file is not None:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        try:
            storage = JournalStorage(JournalFileBackend(file))
        except OSError as exc:
            raise ConfigError("--study", "", f"{file}: {exc.strerror or exc}") from exc
    study = optuna.create_study(
        study_name=STUDY_NAME, storage=storage, direction="minimize", load_if_exists=True
    )
    made_for = study.user_attrs.get("setup")
    if made_for is None:
        study.set_user_attr("setup", setup)
    elif made_for != setup:
        differs = next(k for k in {**made_for, **setup} if made_for.get(k) != setup.get(k))
        raise ConfigError(
            "--study", "", f"{file}: made for another search ({differs} differs): use another file"
        )
    study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.trials))
    return study


def _optimise(
    optuna: Any,
    study: Any,
    search: Any,
    trials: int,
    budget_s: float | None,
    args: argparse.Namespace,
) -> None:
    """Run ``trials`` trials (fewer when the budget runs out), a progress line each."""
    from fplir_companion.cli.progress import CountProgress, console_for

    label = f"tune ({args.model})"
    t0 = time.monotonic()
    with CountProgress(label, trials, console_for(False), plain=True, plain_eta=True) as counter:

        def objective(trial: Any) -> float:
            counter.doing(f"trial {trial.number}")
            try:
                return float(search.trial(trial))
            except (LinkError, MissionError) as exc:
                # A simulator's failure, not the profile's: the trial is left out, the run goes on.
                print(f"{label}: trial {trial.number} not scored: {exc}", flush=True)
                raise
            finally:
                counter.advance()

        study.optimize(
            objective,
            n_trials=trials,
            timeout=budget_s,
            catch=(LinkError, MissionError),
            gc_after_trial=False,
        )
    done = sum(1 for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE)
    print(f"{label}: {done} trials complete in the study ({time.monotonic() - t0:.0f} s this run)")
