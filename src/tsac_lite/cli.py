"""Command line: ``python -m tsac_lite train ...`` runs the same loop as the notebooks; ``study`` runs a study;
``video`` films a run's policy and ``evaluate`` scores it.

The flags are made by tyro from the dataclasses below and from :class:`~tsac_lite.run.config.TrainConfig`: every config
field is a flag (``--steps``, ``--batch-size-per-task``), every section's field a dotted one (``--sac.tau``,
``--sac.hidden-sizes 256 256``), and each field's docstring is its help.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from tsac_lite.experiments.runner import StudyError, StudyStopped
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.faults import TrainingDiverged, TrainingStopped
from tsac_lite.run.files import RunFileError


def _none_means(metavar: str, meaning: str | None = None) -> object:
    """tyro's settings for a flag whose default None means ``meaning`` (or "not given"): ``metavar`` in place of
    tyro's ``{None}|TYPE``, and ``(default: MEANING)``, or no hint, in place of its ``(default: None)``."""
    return tyro.conf.arg(metavar=metavar, help_behavior_hint="" if meaning is None else f"(default: {meaning})")


@dataclass
class Train:
    """Train an agent into a new run directory (--out), or continue one from its last checkpoint (--resume)."""

    config: Annotated[TrainConfig, tyro.conf.arg(name="")] = field(default_factory=TrainConfig)
    out: Annotated[Path | None, _none_means("PATH")] = None
    """New run directory; give it or --resume."""
    resume: Annotated[Path | None, _none_means("RUN")] = None
    """Run directory to continue from its last checkpoint; the flags given change its saved config (only --steps may,
    or after a divergence the optimisation settings)."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = False
    """Also write the metrics as TensorBoard scalars to OUT/tensorboard (needs the tensorboard package)."""


@dataclass
class Study:
    """Run every run of a study (methods x benchmarks x seeds), skipping complete ones and resuming partial ones."""

    study: Annotated[str | None, tyro.conf.Positional, _none_means("[STUDY]")] = None
    """A built-in study name or a study JSON file; without one, --list lists the built-in studies."""
    out: Annotated[Path | None, _none_means("PATH", "runs/study/<the study's name>")] = None
    """Study folder."""
    steps: Annotated[int | None, _none_means("INT", "the study's")] = None
    """Steps per task of every run (may only grow for runs already trained)."""
    workers: Annotated[int | None, _none_means("INT", "one per core")] = None
    """Runs at a time on this machine."""
    device: Annotated[str | None, _none_means("STR", "the study's")] = None
    """Torch device of every run (cpu, cuda); part of each run's config, so a study resumes on the device it started
    on."""
    ray: bool = False
    """Run on Ray instead: one Ray task per run."""
    ray_address: Annotated[str | None, _none_means("STR", "a local Ray instance")] = None
    """Ray cluster address ('auto', 'ray://host:10001')."""
    cpus_per_run: float = 1.0
    """CPUs Ray reserves for each run."""
    gpus_per_run: float = 0.0
    """GPUs Ray reserves for each run (0.5 puts two runs on a GPU)."""
    methods: Annotated[tuple[str, ...] | None, _none_means("STR", "all of the study's")] = None
    """Train only these methods of the study this time (study.json still records them all)."""
    seeds: Annotated[tuple[int, ...] | None, _none_means("INT", "all of the study's")] = None
    """Train only these seeds of the study this time."""
    list: bool = False
    """List the built-in studies, or the runs of STUDY and their states, and exit."""
    export: Annotated[Path | None, _none_means("PATH")] = None
    """Copy the study's small files (study.json; each run's config, provenance, metrics) to this folder and exit."""
    weights: bool = False
    """With --export: also the final policy weights of each finished run, from its last checkpoint
    (policy.safetensors, and policy.json with the config; no critics, no replay buffer); runs still training get
    none."""
    robust: bool = False
    """With --export --weights: also score each exported final policy that has no robust_score.json for its step by
    ``evaluate --robust`` (10 perturbed episodes per task, noise 1e-4) and write it beside the policy."""
    progress: bool = True
    """Show a progress bar."""


@dataclass
class Video:
    """Film a run's policy on every task of its benchmark."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory holding checkpoint.pt, or an exported run holding its final policy.safetensors."""
    out: Annotated[Path | None, _none_means("PATH", "RUN/rollout.mp4")] = None
    """The mp4's path."""
    camera: str = "corner"
    """Meta-World camera name."""
    size: int = 240
    """Frame width and height of each task in pixels."""
    steps: Annotated[int | None, _none_means("INT", "one episode")] = None
    """Frames per task."""
    device: Annotated[str | None, _none_means("STR", "the run's device; cpu for an exported policy")] = None
    """Torch device to act on (cpu, cuda)."""


@dataclass
class Evaluate:
    """Evaluate a run's policy on every task of its benchmark, as the run evaluates it, and print success and return
    per task."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory holding checkpoint.pt, or an exported run holding its final policy.safetensors."""
    episodes: Annotated[int | None, _none_means("INT", "the run's eval_episodes")] = None
    """Evaluation episodes per task."""
    device: Annotated[str | None, _none_means("STR", "the run's device; cpu for an exported policy")] = None
    """Torch device to act on (cpu, cuda)."""
    success: Annotated[str | None, _none_means("STR", "the run's success")] = None
    """Success test to score with: 'standard' (Meta-World v3's own) or 'reward_version' (the one Meta-World computes
    from the run's reward version); the policy is the same, only the scoring changes."""
    robust: bool = False
    """Also score it robustly (tsac_lite.run.evaluation): success over --robust-episodes episodes per task, each with
    its own Gaussian noise of standard deviation --noise on the policy's view of the state."""
    robust_episodes: int = 10
    """With --robust: episodes per task of the perturbed score."""
    noise: float = 1e-4
    """With --robust: the noise's standard deviation (the observation's units, metres for positions)."""
    sweep_goals: int = 0
    """With --robust: also success over this many of each task's train goals, one episode each (0: none)."""
    save: bool = False
    """With --robust: write the per-task scores to RUN/robust_score.json."""


COMMANDS = {"train": Train, "study": Study, "video": Video, "evaluate": Evaluate}


def _join_docstring_lines() -> None:
    """Have tyro print each field's docstring as prose: its lines joined, its paragraphs kept.

    tyro offers no public setting for this, so this wraps the private function that reads field docstrings
    (``tyro._docstrings.parse_docstring_from_object``); with a tyro that lacks it, help keeps the source's line
    breaks and nothing else changes (tests/test_training.py, test_cli_help_prints_a_docstring_as_prose).
    """
    from tyro import _docstrings

    parse = getattr(_docstrings, "parse_docstring_from_object", None)
    if parse is None or getattr(parse, "joins_lines", False):
        return

    def parse_joined(obj: object) -> dict[str, str]:
        return {name: "\n\n".join(" ".join(paragraph.split()) for paragraph in re.split(r"\n\s*\n", doc.strip()))
                for name, doc in parse(obj).items()}

    parse_joined.joins_lines = True  # type: ignore[attr-defined]
    _docstrings.parse_docstring_from_object = parse_joined


_join_docstring_lines()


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


def parse(argv: list[str]) -> Train | Study | Video | Evaluate:
    """The command that ``argv`` names, with its flags. ``train --resume RUN`` reads its defaults from the run's saved
    config, so that the flags given change that config and nothing else."""
    argv = _split_commas(argv)
    if argv and argv[0] in COMMANDS:  # parsed on its own, so that a bad flag's message points to its own --help
        command = tyro.cli(COMMANDS[argv[0]], args=argv[1:], prog=f"python -m tsac_lite {argv[0]}")
    else:
        command = tyro.extras.subcommand_cli_from_dict(COMMANDS, args=argv, prog="python -m tsac_lite")
    if isinstance(command, Train) and command.resume is not None:
        from tsac_lite.run.rundir import RunDir

        saved = RunDir(command.resume).config()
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
        if isinstance(command, Evaluate):
            return _evaluate(command)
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
    from tsac_lite.run.training import train

    if (args.out is None) == (args.resume is None):
        raise ValueError("give exactly one of --out (a new run) and --resume (a run to continue)")
    if args.resume is not None:
        out = train(args.config, args.resume, resume=True, progress=args.progress, tensorboard=args.tensorboard)
    else:
        out = train(args.config, args.out, progress=args.progress, tensorboard=args.tensorboard)
    print(f"run written to {out}")
    return 0


def _video(args: Video) -> int:
    from tsac_lite.experiments.video import film_run

    path = film_run(args.run, args.out, camera=args.camera, size=args.size, steps=args.steps, device=args.device)
    print(f"video written to {path}")
    return 0


def _evaluate(args: Evaluate) -> int:
    from tsac_lite.experiments.tables import format_table
    from tsac_lite.run.evaluation import evaluate_policy
    from tsac_lite.run.policy import load_trained

    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes}: give at least 1 episode per task")
    trained = load_trained(args.run, args.device)
    cfg = trained.config
    if args.episodes is not None:
        cfg = dataclasses.replace(cfg, eval_episodes=args.episodes)
    if args.success is not None:
        cfg = dataclasses.replace(cfg, success=args.success)
    cfg.validate()  # as train validates a config: the error names the field (and the valid success tests)
    result = evaluate_policy(cfg, trained.agent)
    rows = [{"task": name, "success": float(s), "return": float(r)}
            for name, s, r in zip(trained.task_names, result["success"], result["return"])]
    print(f"{args.run}: {cfg.algo} on {cfg.benchmark}, seed {cfg.seed}, trained {trained.step:,} steps per task; "
          f"{cfg.eval_episodes} episode(s) per task, deterministic policy, {cfg.goals} goals, {cfg.reward_version} "
          f"rewards, success test {cfg.success!r}")
    print(format_table(rows, {"task": "task", "success": "success", "return": "return"}, digits=2))
    print(f"mean success {result['success'].mean():.3f} over {len(rows)} tasks "
          f"({int((result['success'] > 0).sum())} solved at least once), mean return {result['return'].mean():.1f}")
    if args.robust:
        _robust(args, trained, cfg, result["success"])
    elif (args.save, args.sweep_goals, args.noise, args.robust_episodes) != (False, 0, Evaluate.noise,
                                                                              Evaluate.robust_episodes):
        raise ValueError("--robust-episodes, --noise, --sweep-goals and --save apply to the robust score: add --robust")
    return 0


def _score_exported(dest: Path) -> None:
    """``study --export DEST --weights --robust``: the robust scores of every final policy in DEST that has none for
    its step."""
    from tsac_lite.run import evaluation
    from tsac_lite.run.files import load_json
    from tsac_lite.run.policy import POLICY_WEIGHTS_FILE, load_policy
    from tsac_lite.run.rundir import ROBUST_SCORE_FILE

    for weights in sorted(Path(dest).glob(f"*/*/seed*/{POLICY_WEIGHTS_FILE}")):
        policy = load_policy(weights.parent)
        record = weights.parent / ROBUST_SCORE_FILE
        if record.exists() and load_json(record).get("step") == policy.step:
            continue
        scores = evaluation.score_and_save(weights.parent, policy)
        alone = (f"; the SP alone: perturbed {scores['perturbed_sp'].mean():.3f}, protocol "
                 f"{scores['protocol_sp'].mean():.3f}" if "perturbed_sp" in scores else "")
        print(f"{record}: perturbed {scores['perturbed'].mean():.3f}, protocol {scores['protocol'].mean():.3f}{alone}")


def _robust(args: Evaluate, trained, cfg, protocol) -> None:
    """The robust scores of ``evaluate --robust``: printed per task, and saved with --save."""
    from tsac_lite.experiments.tables import format_table
    from tsac_lite.run import evaluation

    scores = evaluation.robust_scores(cfg, trained.agent, goals=args.sweep_goals, episodes=args.robust_episodes,
                                      noise=args.noise, protocol=protocol)
    rows = [{"task": name, **{k: float(v[i]) for k, v in scores.items()}} for i, name in enumerate(trained.task_names)]
    print(f"\nrobust scores: perturbed = {args.robust_episodes} episodes per task, observation noise "
          f"{args.noise:g}" + (f"; goals = {args.sweep_goals} train goals per task" if args.sweep_goals else ""))
    print(format_table(rows, {"task": "task", **{k: k for k in scores}}, digits=2))
    print("mean " + ", ".join(f"{k} {v.mean():.3f}" for k, v in scores.items()))
    if args.save:
        path = evaluation.save_scores(args.run, trained, cfg, scores, episodes=args.robust_episodes,
                                      noise=args.noise)
        print(f"written to {path}")


def _study(args: Study) -> int:
    from tsac_lite.experiments import runner
    from tsac_lite.experiments import study as study_lib
    from tsac_lite.experiments.catalogue import STUDIES, load_study
    from tsac_lite.experiments.export import export

    if args.robust and not args.weights:
        raise ValueError("--robust scores the exported final policies: give it with --export DEST --weights")
    if args.weights and args.export is None:
        raise ValueError("--weights adds the final policies to an export: give it with --export DEST")
    ray_only = [flag for flag, given in (("--ray-address", args.ray_address is not None),
                                         ("--cpus-per-run", args.cpus_per_run != Study.cpus_per_run),
                                         ("--gpus-per-run", args.gpus_per_run != Study.gpus_per_run)) if given]
    if ray_only and not args.ray:
        raise ValueError(f"{', '.join(ray_only)} {'applies' if len(ray_only) == 1 else 'apply'} only to a study on "
                         "Ray: add --ray (or use --workers N on this machine)")
    if args.study is None:
        if not args.list:
            raise ValueError(f"name a study (one of {sorted(STUDIES)}, or a JSON file), or pass --list")
        for name, s in STUDIES.items():
            print(f"{name}: {s.description}")
        return 0
    study = load_study(args.study)
    if args.steps is not None:
        study = study.with_steps(args.steps)
    if args.device is not None:
        study = dataclasses.replace(study, overrides={**study.overrides, "device": args.device})
    out = args.out or Path("runs/study") / study.name
    if args.export is not None:
        print(f"exported {out} to {export(out, args.export, weights=args.weights)}")
        if args.robust:
            _score_exported(args.export)
        return 0
    if args.list:
        from tsac_lite.experiments.study_record import progress_table
        from tsac_lite.experiments.tables import format_table

        print(f"{study.name}: {study.description}\nfolder: {out}\n")
        todo = [spec for spec, state in study_lib.run_order(study_lib.plan(study), out) if state != "complete"]
        queue = {str(spec.path): str(k) for k, spec in enumerate(todo, 1)}
        rows = [{**row, "queue": queue.get(row["run"], ""),
                 **{k: "—" if math.isnan(row[k]) else f"{row[k]:.1f}" for k in ("rate", "hours_left")}}
                for row in progress_table(out, study=study)]
        print(format_table(rows, {
            "run": "run", "state": "state", "steps": f"steps of {study.steps:,}", "last_eval": "last evaluation",
            "last": "last 5", "rate": "steps/s", "hours_left": "hours left", "sessions": "sessions",
            "commit": "last commit", "queue": "queue"}))
        print("\nsteps/s: a partial run's pace over its last 5 evaluations (evaluation included); hours left: to "
              f"{study.steps:,} steps at that pace\n"
              "queue: the order in which the study, started now, takes the runs not complete (those begun first)")
        return 0
    if args.ray and (args.methods is not None or args.seeds is not None):
        raise ValueError("--methods and --seeds restrict a study on this machine; on Ray give a study file of those "
                         "runs")
    if args.ray:
        results = runner.run_ray(study, out, address=args.ray_address, cpus_per_run=args.cpus_per_run,
                                 gpus_per_run=args.gpus_per_run, progress=args.progress)
    else:
        results = runner.run_local(study, out, workers=args.workers, progress=args.progress,
                                   methods=None if args.methods is None else list(args.methods),
                                   seeds=None if args.seeds is None else list(args.seeds))
    for r in results:
        print(f"  {r['run']:40s} {r['status']:20s} {r['steps']:,d} steps")
    print(f"study {study.name} written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
