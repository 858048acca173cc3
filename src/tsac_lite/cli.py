"""Command line: ``python -m tsac_lite train ...`` runs the same loop as the notebooks; ``study`` runs a study;
``video`` films a checkpoint.

The flags are made by tyro from the dataclasses below and from :class:`~tsac_lite.config.TrainConfig`: every config
field is a flag (``--steps``, ``--batch-size-per-task``), every section's field a dotted one (``--sac.tau``,
``--sac.hidden-sizes 256 256``), and each field's docstring is its help.
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from tsac_lite import config as config_lib
from tsac_lite.checkpoint import RunFileError
from tsac_lite.config import ConfigError, TrainConfig
from tsac_lite.faults import TrainingDiverged, TrainingStopped
from tsac_lite.study import StudyError, StudyStopped


@dataclass
class Train:
    """Train an agent into a new run directory (--out), or continue one from its last checkpoint (--resume)."""

    config: Annotated[TrainConfig, tyro.conf.arg(name="")] = field(default_factory=TrainConfig)
    out: Path | None = None
    """New run directory."""
    resume: Path | None = None
    """Run directory to continue from its last checkpoint; the flags given change its saved config (only --steps may,
    or after a divergence the optimisation settings)."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = False
    """Also write the metrics as TensorBoard scalars to OUT/tensorboard (needs the tensorboard package)."""


@dataclass
class Study:
    """Run every run of a study (methods x benchmarks x seeds), skipping complete ones and resuming partial ones."""

    study: tyro.conf.Positional[str | None] = None
    """A built-in study name or a study JSON file (none: --list lists the built-in studies)."""
    out: Path | None = None
    """Study folder (default: runs/study/<name>)."""
    steps: int | None = None
    """Override the study's steps per task (may only grow for runs already trained)."""
    workers: int | None = None
    """Runs at a time on this machine (default: one per core)."""
    device: str | None = None
    """Torch device of every run (cpu, cuda); part of each run's config, so a study resumes on the device it started
    on."""
    ray: bool = False
    """Run on Ray instead: one Ray task per run."""
    ray_address: str | None = None
    """Ray cluster address ('auto', 'ray://host:10001'); default: a local Ray instance."""
    cpus_per_run: float = 1.0
    """Ray resources per run."""
    gpus_per_run: float = 0.0
    """Ray resources per run."""
    list: bool = False
    """List the built-in studies, or the runs of STUDY and their states, and exit."""
    export: Path | None = None
    """Copy the study's small files (study.json; each run's config, provenance, metrics) to this folder and exit."""
    weights: bool = False
    """With --export: also each run's final policy weights, from its last checkpoint (policy.safetensors, and
    policy.json with the config; no critics, no replay buffer)."""
    progress: bool = True
    """Show a progress bar."""


@dataclass
class Video:
    """Film a run's policy on every task of its benchmark."""

    run: tyro.conf.Positional[Path]
    """Run directory holding checkpoint.pt."""
    out: Path | None = None
    """The mp4's path (default: RUN/rollout.mp4)."""
    camera: str = "corner"
    """Meta-World camera name."""
    size: int = 240
    """Frame width and height of each task in pixels."""
    steps: int | None = None
    """Frames per task (default: one episode)."""


COMMANDS = {"train": Train, "study": Study, "video": Video}


def _tuple_flags(cls: type = TrainConfig, prefix: str = "--") -> set[str]:
    """The flags of the config's tuple fields (``--sac.hidden-sizes``)."""
    flags, hints = set(), typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            flags |= _tuple_flags(hint, f"{prefix}{f.name}.")
        elif typing.get_origin(hint) is tuple:
            flags.add(prefix + f.name.replace("_", "-"))
    return flags


def _split_commas(argv: list[str]) -> list[str]:
    """``--sac.hidden-sizes 256,256`` as ``--sac.hidden-sizes 256 256``: both spellings of a tuple are accepted."""
    tuple_flags, out = _tuple_flags(), []
    for i, token in enumerate(argv):
        if i > 0 and argv[i - 1] in tuple_flags and "," in token:
            out += [part for part in token.split(",") if part]
        elif "=" in token and token.split("=", 1)[0] in tuple_flags:
            flag, value = token.split("=", 1)
            out += [flag, *[part for part in value.split(",") if part]]
        else:
            out.append(token)
    return out


def parse(argv: list[str]) -> Train | Study | Video:
    """The command that ``argv`` names, with its flags. ``train --resume RUN`` reads its defaults from the run's saved
    config, so that the flags given change that config and nothing else."""
    argv = _split_commas(argv)
    command = tyro.extras.subcommand_cli_from_dict(COMMANDS, args=argv, prog="python -m tsac_lite")
    if isinstance(command, Train) and command.resume is not None:
        from tsac_lite.checkpoint import CONFIG_FILE, load_json

        saved_path = command.resume / CONFIG_FILE
        if not saved_path.exists():
            raise FileNotFoundError(f"cannot resume: {saved_path} does not exist")
        saved = config_lib.from_dict(TrainConfig, load_json(saved_path))
        command = tyro.cli(Train, args=argv[1:], default=Train(config=saved), prog="python -m tsac_lite train")
    return command


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        command = parse(argv)
        if isinstance(command, Train):
            return _train(command)
        if isinstance(command, Study):
            return _study(command)
        return _video(command)
    except SystemExit as exit_:  # tyro has printed the help, or what is wrong with a flag
        return exit_.code if isinstance(exit_.code, int) else 2
    except (ConfigError, FileExistsError, FileNotFoundError, ValueError, ImportError, RunFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (StudyError, TrainingDiverged) as err:  # a run diverged, or some runs of a study failed
        print(f"error: {err}", file=sys.stderr)
        return 1
    except (TrainingStopped, StudyStopped) as stopped:  # asked to stop, and stopped with a checkpoint
        print(stopped, file=sys.stderr)
        return 0


def _train(args: Train) -> int:
    from tsac_lite.training import train

    if (args.out is None) == (args.resume is None):
        raise ValueError("give exactly one of --out (a new run) and --resume (a run to continue)")
    if args.resume is not None:
        out = train(args.config, args.resume, resume=True, progress=args.progress, tensorboard=args.tensorboard)
    else:
        out = train(args.config, args.out, progress=args.progress, tensorboard=args.tensorboard)
    print(f"run written to {out}")
    return 0


def _video(args: Video) -> int:
    from tsac_lite.video import film_run

    path = film_run(args.run, args.out, camera=args.camera, size=args.size, steps=args.steps)
    print(f"video written to {path}")
    return 0


def _study(args: Study) -> int:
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
        print(f"exported {out} to {study_lib.export(out, args.export, weights=args.weights)}")
        return 0
    if args.list:
        print(f"{study.name}: {study.description}\nfolder: {out}")
        for spec, state, steps in study_lib.status(study, out):
            print(f"  {str(spec.path):40s} {state:9s} {steps:>9,d} / {study.steps:,d} steps")
        return 0
    if args.ray:
        results = study_lib.run_ray(study, out, address=args.ray_address, cpus_per_run=args.cpus_per_run,
                                    gpus_per_run=args.gpus_per_run, progress=args.progress)
    else:
        results = study_lib.run_local(study, out, workers=args.workers, progress=args.progress)
    for r in results:
        print(f"  {r['run']:40s} {r['status']:20s} {r['steps']:,d} steps")
    print(f"study {study.name} written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
