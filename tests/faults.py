"""Run the jaxlander CLI with faults planted from outside the library, for the crash tests.

`python tests/faults.py FAULT=N [CLI ARGS ...]` runs `jaxlander.cli.main(CLI ARGS)` in this process,
SIGKILLing it in its N-th checkpoint save:

- `kill-before-save=N`: as the save starts (the log offsets taken, nothing of it written yet);
- `kill-in-save=N`: right after `state.npz` is written and before `host.npz`, leaving the save's
  `.tmp-` directory half written (a kill that can land nowhere else by chance);
- `kill-after-save=N`: right after the checkpoint is renamed into place (and older ones pruned);
- `kill-after-ask=N`: right after a tune's N-th Optuna ask is in its storage (before any checkpoint
  can record it);
- `kill-after-tell=N`: right after a tune's N-th tell of a finished trial is in its storage;
- `kill-in-prune=N`: in a tune's N-th pruning decision that moves a halving pruner's rungs: after
  the decision is in its storage, before the rungs it holds are (api/trials.py's order).

The seams are `jaxlander.runtime.checkpoint.save_run`, `_write` and `save`, and `api.trials.Trials.ask`,
`finished` and `_decide`, wrapped here; the library carries no hook of its own.
"""

from __future__ import annotations

import os
import signal
import sys


def _kill() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def kill_before_save(n: int) -> None:
    """SIGKILL this process as its n-th checkpoint save starts."""
    from jaxlander.runtime import checkpoint

    save_run, saves = checkpoint.save_run, 0

    def saving(*args, **kwargs):
        nonlocal saves
        saves += 1
        if saves == n:
            _kill()
        return save_run(*args, **kwargs)

    checkpoint.save_run = saving


def kill_in_save(n: int) -> None:
    """SIGKILL this process inside its n-th checkpoint save, between its first and second file."""
    from jaxlander.runtime import checkpoint

    write, saves = checkpoint._write, 0

    def writing(path, fn):
        nonlocal saves
        write(path, fn)
        if path.name == "state.npz":
            saves += 1
            if saves == n:
                _kill()

    checkpoint._write = writing


def kill_after_save(n: int) -> None:
    """SIGKILL this process once its n-th checkpoint is in place."""
    from jaxlander.runtime import checkpoint

    save, saves = checkpoint.save, 0

    def saved(*args, **kwargs):
        nonlocal saves
        path = save(*args, **kwargs)
        saves += 1
        if saves == n:
            _kill()
        return path

    checkpoint.save = saved


def kill_after_ask(n: int) -> None:
    """SIGKILL this process once its n-th Optuna ask (a tune's trial) is written."""
    from jaxlander.api import trials

    ask, asks = trials.Trials.ask, 0

    def asked(self, *args, **kwargs):
        nonlocal asks
        params = ask(self, *args, **kwargs)
        asks += 1
        if asks == n:
            _kill()
        return params

    trials.Trials.ask = asked


def kill_after_tell(n: int) -> None:
    """SIGKILL this process once its n-th tell of a finished trial (complete or failed) is written."""
    from jaxlander.api import trials

    finished, tells = trials.Trials.finished, 0

    def told(self, rec, wall):
        nonlocal tells
        before = len(self.told)
        finished(self, rec, wall)
        if len(self.told) > before and self._trial(rec.index).state.is_finished():
            tells += 1
            if tells == n:
                _kill()

    trials.Trials.finished = told


def kill_in_prune(n: int) -> None:
    """SIGKILL this process in its n-th pruning decision that holds rungs, between the decision's
    write and its rungs' (the storage then has the decision, and not the pruner's state it holds)."""
    from jaxlander.api import trials

    decide, decisions = trials.Trials._decide, 0

    def decided(study, ft, step, score):
        nonlocal decisions
        record = decide(study, ft, step, score)
        if record["rungs"]:
            decisions += 1
            if decisions == n:
                study._storage.set_trial_system_attr = lambda *args, **kwargs: _kill()  # the rungs' first write
        return record

    trials.Trials._decide = staticmethod(decided)


FAULTS = {
    "kill-before-save": kill_before_save,
    "kill-in-save": kill_in_save,
    "kill-after-save": kill_after_save,
    "kill-after-ask": kill_after_ask,
    "kill-after-tell": kill_after_tell,
    "kill-in-prune": kill_in_prune,
}


def main(argv: list[str]) -> int:
    while argv and "=" in argv[0] and argv[0].split("=")[0] in FAULTS:
        name, value = argv.pop(0).split("=")
        FAULTS[name](int(value))
    from jaxlander.cli import main as cli

    return cli(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
