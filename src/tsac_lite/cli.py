"""Command line: ``python -m tsac_lite train ...`` runs the same loop as the notebooks; ``video`` films a checkpoint.

Every field of :class:`~tsac_lite.config.TrainConfig` is a flag (``--steps``, ``--batch-size-per-task``) and every
SAC field a dotted one (``--sac.tau``); the help text of each is the field's docstring.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from pathlib import Path
from typing import Any

from tsac_lite import config as config_lib
from tsac_lite.checkpoint import RunFileError
from tsac_lite.config import ConfigError, TrainConfig
from tsac_lite.faults import TrainingDiverged, TrainingStopped
from tsac_lite.study import StudyError, StudyStopped


def _parse_value(hint: Any, text: str) -> Any:
    """Convert a flag's text to the field's type (int, float, str, bool, optional, tuple of ints)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if text.lower() == "none" and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _parse_value(hint, text)
    if origin is tuple:
        return tuple(int(x) for x in text.replace(",", " ").split())
    if hint is bool:
        if text.lower() in ("1", "true", "yes"):
            return True
        if text.lower() in ("0", "false", "no"):
            return False
        raise ValueError(f"{text!r} is not a boolean (true/false)")
    return hint(text)


def _add_config_flags(parser: argparse.ArgumentParser, cls: type, prefix: str = "") -> None:
    docs, hints = config_lib.field_docs(cls), typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            _add_config_flags(parser, hint, prefix + f.name + ".")
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        flag = "--" + prefix + f.name.replace("_", "-")
        parser.add_argument(flag, dest=prefix + f.name, default=None, metavar=_metavar(hint),
                            help=f"{docs.get(f.name, '')} (default: {default})")


def _metavar(hint: Any) -> str:
    if typing.get_origin(hint) is tuple:
        return "INTS"
    name = getattr(hint, "__name__", None)
    return (name or "VALUE").upper()


def _apply_overrides(cfg: Any, values: dict[str, str]) -> Any:
    """A copy of ``cfg`` with dotted-path flags given as text: each read as its field's type, then applied by
    :func:`tsac_lite.config.with_overrides`, the mechanism studies use. A bad value raises ConfigError naming it."""
    typed: dict[str, Any] = {}
    for path, text in values.items():
        hint = _field_hint(type(cfg), path)
        try:
            typed[path] = _parse_value(hint, text)
        except ValueError as err:
            raise ConfigError(f"{path}: cannot read {text!r} as {_metavar(hint).lower()} ({err})") from None
    return config_lib.with_overrides(cfg, typed)


def _field_hint(cls: type, path: str) -> Any:
    """The type of the field at a dotted path ('sac.tau') of a config dataclass."""
    *sections, name = path.split(".")
    for section in sections:
        cls = typing.get_type_hints(cls)[section]
    return typing.get_type_hints(cls)[name]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tsac_lite", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train an agent into a run directory (or resume one)",
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    where = train.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=Path, help="new run directory")
    where.add_argument("--resume", type=Path, help="run directory to continue from its last checkpoint")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.add_argument("--tensorboard", action="store_true", help="also write the metrics as TensorBoard scalars to "
                       "OUT/tensorboard (needs the tensorboard package)")
    _add_config_flags(train, TrainConfig)

    video = sub.add_parser("video", help="film a run's policy on every task of its benchmark")
    video.add_argument("run", type=Path, help="run directory holding checkpoint.pt")
    video.add_argument("--out", type=Path, default=None, help="mp4 path (default: RUN/rollout.mp4)")
    video.add_argument("--camera", default="corner", help="Meta-World camera name")
    video.add_argument("--size", type=int, default=240, help="frame width and height of each task in pixels")
    video.add_argument("--steps", type=int, default=None, help="frames per task (default: one episode)")

    study = sub.add_parser("study", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                           help="run every run of a study (methods x benchmarks x seeds), skipping complete ones "
                           "and resuming partial ones")
    study.add_argument("study", nargs="?", default=None,
                       help="a built-in study name or a study JSON file (none: --list lists the built-in studies)")
    study.add_argument("--out", type=Path, default=None, help="study folder (default: runs/study/<name>)")
    study.add_argument("--steps", type=int, default=None, help="override the study's steps per task (may only grow "
                       "for runs already trained)")
    study.add_argument("--workers", type=int, default=None,
                       help="runs at a time on this machine (default: one per core)")
    study.add_argument("--device", default=None, help="torch device of every run (cpu, cuda); part of each run's "
                       "config, so a study resumes on the device it started on")
    study.add_argument("--ray", action="store_true", help="run on Ray instead: one Ray task per run")
    study.add_argument("--ray-address", default=None, help="Ray cluster address ('auto', 'ray://host:10001'); "
                       "default: a local Ray instance")
    study.add_argument("--cpus-per-run", type=float, default=1.0, help="Ray resources per run")
    study.add_argument("--gpus-per-run", type=float, default=0.0, help="Ray resources per run")
    study.add_argument("--list", action="store_true", help="list the built-in studies, or the runs of STUDY and "
                       "their states, and exit")
    study.add_argument("--export", type=Path, default=None, metavar="DEST",
                       help="copy the study's small files (study.json; each run's config, provenance, metrics) to "
                       "DEST, as data/results/ holds them, and exit")
    study.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "train":
            return _train(args)
        if args.command == "study":
            return _study(args)
        return _video(args)
    except (ConfigError, FileExistsError, FileNotFoundError, ValueError, ImportError, RunFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (StudyError, TrainingDiverged) as err:  # a run diverged, or some runs of a study failed
        print(f"error: {err}", file=sys.stderr)
        return 1
    except (TrainingStopped, StudyStopped) as stopped:  # asked to stop, and stopped with a checkpoint
        print(stopped, file=sys.stderr)
        return 0


def _train(args: argparse.Namespace) -> int:
    from tsac_lite.checkpoint import CONFIG_FILE, load_json
    from tsac_lite.training import train

    skip = {"out", "resume", "no_progress", "command", "tensorboard"}
    overrides = {k: v for k, v in vars(args).items() if k not in skip and v is not None}
    if args.resume is not None:
        saved_path = args.resume / CONFIG_FILE
        if not saved_path.exists():
            raise FileNotFoundError(f"cannot resume: {saved_path} does not exist")
        base = config_lib.from_dict(TrainConfig, load_json(saved_path))
        cfg = _apply_overrides(base, overrides) if overrides else None
        out = train(cfg, args.resume, resume=True, progress=not args.no_progress, tensorboard=args.tensorboard)
    else:
        cfg = _apply_overrides(TrainConfig(), overrides)
        out = train(cfg, args.out, progress=not args.no_progress, tensorboard=args.tensorboard)
    print(f"run written to {out}")
    return 0


def _video(args: argparse.Namespace) -> int:
    from tsac_lite.video import film_run

    path = film_run(args.run, args.out, camera=args.camera, size=args.size, steps=args.steps)
    print(f"video written to {path}")
    return 0


def _study(args: argparse.Namespace) -> int:
    from tsac_lite import study as study_lib

    if args.study is None:
        if not args.list:
            raise ValueError(f"name a study (one of {sorted(study_lib.STUDIES)}, or a JSON file), or pass --list")
        for name, s in study_lib.STUDIES.items():
            print(f"{name}: {s.description}")
        return 0
    study = study_lib.load_study(args.study)
    if args.steps is not None:
        study = study.with_steps(args.steps)
    if args.device is not None:
        study = dataclasses.replace(study, overrides={**study.overrides, "device": args.device})
    out = args.out or Path("runs/study") / study.name
    if args.export is not None:
        print(f"exported {out} to {study_lib.export(out, args.export)}")
        return 0
    if args.list:
        print(f"{study.name}: {study.description}\nfolder: {out}")
        for spec, state, steps in study_lib.status(study, out):
            print(f"  {str(spec.path):40s} {state:9s} {steps:>9,d} / {study.steps:,d} steps")
        return 0
    if args.ray:
        results = study_lib.run_ray(study, out, address=args.ray_address, cpus_per_run=args.cpus_per_run,
                                    gpus_per_run=args.gpus_per_run, progress=not args.no_progress)
    else:
        results = study_lib.run_local(study, out, workers=args.workers, progress=not args.no_progress)
    for r in results:
        print(f"  {r['run']:40s} {r['status']:20s} {r['steps']:,d} steps")
    print(f"study {study.name} written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
