"""What can go wrong in a long run, and what a run does then: a polite stop (SIGINT, SIGTERM, a stop file) and a
divergence (a loss, Q or parameter that is no longer finite). A damaged or unwritable file is a
:class:`~tsac_lite.run.files.RunFileError` (of a checkpoint: a ``CheckpointError``; of metrics.csv: a
``MetricsError``)."""

from __future__ import annotations

import datetime
import math
import signal
import sys
import threading
from pathlib import Path

import torch
from tqdm.auto import tqdm

from tsac_lite.run.files import save_json

FAILURE_FILE = "failure.json"
"""Written beside the checkpoint when a run diverges: what stopped being finite, when, and the way out."""
RECOVERY_FIELDS = ("precision", "sac.actor_lr", "sac.critic_lr", "sac.alpha_lr", "sac.adam_eps", "sac.grad_clip",
                   "tsac.lambda_lr")
"""What a resume may change, besides ``steps``, once a run has diverged (it has a ``failure.json``): how it optimises,
not what it is. A resume with the same settings would replay the same divergence."""


class TrainingStopped(KeyboardInterrupt):
    """A run stopped on request (SIGINT, SIGTERM or a stop file) after writing a checkpoint; a resume continues it
    exactly on the CPU, and on an accelerator with its random generators restored (its kernels need not be bitwise
    deterministic). A KeyboardInterrupt, so code that lets Ctrl-C through lets this through too."""

    def __init__(self, out: str | Path, step: int, reason: str):
        self.out, self.step, self.reason = Path(out), step, reason
        super().__init__(f"{reason}: {self.out} stopped at step {step:,} with a checkpoint; continue it with "
                         f"`python -m tsac_lite train --resume {self.out}`")

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self):
        return type(self), (self.out, self.step, self.reason)


class TrainingDiverged(RuntimeError):
    """A loss, Q or parameter stopped being finite. The last good checkpoint is kept; ``failure`` is what
    ``failure.json`` holds."""

    def __init__(self, message: str, failure: dict):
        super().__init__(message)
        self.failure = failure

    def __reduce__(self):
        return type(self), (str(self), self.failure)


class StopRequest:
    """Asks a run to stop at its next exact checkpoint (the next episode boundary): on SIGINT or SIGTERM, while
    training runs in the main thread, or once ``stop_file`` exists. A second signal stops at once (KeyboardInterrupt),
    and the run then resumes from its last checkpoint. Subclasses change what a request does by overriding
    :meth:`stop` (a study's writes its stop file)."""

    message = ("finishing this episode to write an exact checkpoint, then stopping (send it again to stop at once; "
               "the run then resumes from its last checkpoint)")
    """What the first signal prints after its name."""

    def __init__(self, stop_file: str | Path | None = None):
        self.stop_file = Path(stop_file) if stop_file is not None else None
        self.reason: str | None = None
        self._previous: dict = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    def _handle(self, signum, frame) -> None:
        if self.reason is not None:
            raise KeyboardInterrupt  # asked twice: stop now
        self.stop(signal.Signals(signum).name)
        tqdm.write(f"{self.reason}: {self.message}", file=sys.stderr)

    def stop(self, reason: str) -> None:
        """Record the request."""
        self.reason = reason

    def requested(self) -> str | None:
        """Why the run should stop, or None."""
        if self.reason is None and self.stop_file is not None and self.stop_file.exists():
            self.reason = f"stop requested ({self.stop_file})"
        return self.reason


class DivergenceCheck:
    """Stops a run whose losses, Q or parameters are no longer finite, before a checkpoint or a metrics row records
    them. Checked at every episode boundary and evaluation from the sums of the logged metrics (a NaN or inf in any
    update since the last row makes its sum non-finite), so the check costs no device sync per update."""

    def __init__(self, out: Path, step: int):
        self.out, self.checked = out, step

    def check(self, step: int, stats, agent, last_checkpoint: int | None,
              parameters: bool = False) -> None:
        bad = [k for k, v in stats.sums.items() if k in agent.watched and not math.isfinite(float(v))]
        if parameters or bad:
            bad += [f"parameter {k}" for k, v in agent.state_dict().items()
                    if v.is_floating_point() and not bool(torch.isfinite(v).all())]
        if not bad:
            self.checked = step
            return
        kept = (f"the last good checkpoint (step {last_checkpoint:,}) is kept" if last_checkpoint is not None
                else "there is no checkpoint yet: a resume starts the run again")
        failure = {"error": "not finite", "quantities": bad, "after_step": self.checked, "by_step": step,
                   "checkpoint_step": last_checkpoint, "time": utc_now(), "recovery_fields": list(RECOVERY_FIELDS)}
        save_json(self.out / FAILURE_FILE, failure)
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise TrainingDiverged(
            f"training diverged: {shown} stopped being finite between step {self.checked:,} and step {step:,} of "
            f"{self.out}; {kept} and {self.out / FAILURE_FILE} says what happened. The same settings would diverge "
            f"again: resume with changed optimisation settings, e.g. `python -m tsac_lite train --resume {self.out} "
            f"--sac.critic-lr 1e-4 --sac.grad-clip 10` (a resume may now change {', '.join(RECOVERY_FIELDS)})",
            failure)


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
