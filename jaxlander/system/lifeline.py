"""Stop signals, and children that follow their launcher: no orphans, no lost hang-up.

- **Stop signals** (`stop_signals`): SIGINT, SIGTERM, SIGUSR2 (SLURM's preemption warning) and
  SIGHUP (a closed terminal) each ask a run to checkpoint at its next step boundary and stop, with
  exit 128 + the signal. Under `nohup` SIGHUP stays ignored (a handler goes only where it is not).
- **Following the launcher** (`follow_launcher`, in each child a launcher starts with `child_env`):
  the child asks the kernel for SIGTERM when its parent dies (Linux PR_SET_PDEATHSIG through libc's
  prctl; no preexec_fn, unsafe in a threaded launcher), then compares getppid() with the
  launcher's pid to close the race of a launcher that died first. The signal fires when the
  *thread* that forked the child exits, so the launchers fork from the thread that waits for the
  children. Elsewhere a daemon thread polls getppid() every POLL_S. Either way the child gets
  SIGTERM, a stop request, and checkpoints. What each costs: benchmarks/lifeline.py.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

ENV = "JAXLANDER_LAUNCHER_PID"  # set by a launcher in its child's environment; the child pops it
POLL_S = 1.0  # the watch thread's period: a launcher's death is noticed within this (the issue asks 5 s)
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def stop_signals() -> tuple:
    """The signals that ask for a checkpoint and a stop here: SIGINT, SIGTERM, SIGUSR2, and SIGHUP
    unless this process ignores it (nohup)."""
    found = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2)
    hup = getattr(signal, "SIGHUP", None)
    if hup is not None and signal.getsignal(hup) is not signal.SIG_IGN:
        found += (hup,)
    return found


def child_env(env: dict | None = None) -> dict:
    """The environment of a child that must follow this process: `env` (default this one's) with
    this pid in ENV."""
    return {**(os.environ if env is None else env), ENV: str(os.getpid())}


def follow_launcher(environ=os.environ) -> str | None:
    """In a child started with child_env: arrange a SIGTERM to this process when its launcher is
    gone. Returns how ("pdeathsig" or "watch"; None where no launcher is named). ENV is removed,
    so this process's own children do not take its launcher for theirs."""
    text = environ.pop(ENV, None)
    if not text or not text.isdigit():
        return None
    launcher = int(text)
    how = "pdeathsig" if _death_signal(signal.SIGTERM) else "watch"
    if how == "watch":
        threading.Thread(target=_watch, args=(launcher,), name="jaxlander-follow-launcher", daemon=True).start()
    elif os.getppid() != launcher:  # it died before the prctl: the kernel will not tell us
        os.kill(os.getpid(), signal.SIGTERM)
    return how


def _death_signal(signum: int) -> bool:
    """Ask the kernel for `signum` when the parent (the thread that forked us) exits; False where
    that cannot be had (not Linux, no libc)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)  # this process's own symbols, libc's among them: no lookup
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(launcher: int, every: float = POLL_S) -> None:
    """The fallback: poll the parent pid; once it is no longer `launcher`, send SIGTERM to this
    process (its main thread's handler then stops the run) and end."""
    stopped = threading.Event()
    while not stopped.wait(every):
        if os.getppid() != launcher:
            os.kill(os.getpid(), signal.SIGTERM)
            return
