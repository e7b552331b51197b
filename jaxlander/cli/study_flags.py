"""The train command's study and video flags: shards of a population (--shards, --shard, --merge),
where they run (--launcher, Ray) and how (cores, GPUs, retries, the watchdog), and the greedy
videos recorded during training. Nothing here imports JAX.
"""

from __future__ import annotations

from jaxlander.study.options import COMPILE_TIMEOUT_S, LAUNCHERS, STALL_TIMEOUT_S

DEFAULT_VIDEO_EVERY = 100
SHARD_FLAGS = (
    "shards",
    "shard",
    "merge",
    "launcher",
    "ray_address",
    "cpus_per_shard",
    "gpus_per_shard",
    "retries",
    "stall_timeout",
    "compile_timeout",
)
LAUNCHER_ONLY = ("launcher", "ray_address", "gpus_per_shard", "retries", "stall_timeout", "compile_timeout")


def add_video_flags(parser) -> None:
    """The train command's video flags (api/video.py records them)."""
    parser = parser.add_argument_group("videos during training")
    parser.add_argument(
        "--capture-video",
        action="store_true",
        help="record a greedy episode on a separate render env every --video-every episodes "
        "of each --video-agents agent, to RUN_DIR/videos/agent<a>-ep<k>.mp4 "
        "(needs pip install 'jaxlander[video]')",
    )
    parser.add_argument(
        "--video-every",
        type=int,
        default=None,
        metavar="N",
        help=f"episodes between videos (default {DEFAULT_VIDEO_EVERY})",
    )
    parser.add_argument(
        "--video-agents",
        type=int,
        nargs="+",
        default=None,
        metavar="A",
        help="the agents (population indices) to film (default 0)",
    )


def add_study_flags(parser) -> None:
    """The study flags of `jaxlander train`."""
    parser = parser.add_argument_group("studies: shards of a population, on the local machine, Ray or SLURM")
    parser.add_argument(
        "--shards",
        type=int,
        default=None,
        metavar="N",
        help="split the agents (seeds x grid) into N populations, each its own run directory "
        "OUT/shards/<i>/, run by --launcher; merged into OUT when all are done",
    )
    parser.add_argument(
        "--shard",
        default=None,
        metavar="I/N",
        help="run shard I of N (from 0) in this process, e.g. as a SLURM array task; it "
        "continues the shard if it has started already",
    )
    parser.add_argument(
        "--launcher",
        choices=LAUNCHERS,
        default=None,
        help="where --shards run: local processes (default) or Ray tasks (pip install 'jaxlander[ray]')",
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="the Ray cluster (default $RAY_ADDRESS; neither: a local Ray starts)",
    )
    _add_launcher_flags(parser)


def _add_launcher_flags(parser) -> None:
    """The study flags of how a launcher runs its shards: cores, GPUs, retries, the watchdog."""
    parser.add_argument(
        "--cpus-per-shard",
        type=int,
        default=None,
        metavar="K",
        help="cores each shard claims and runs on (local default: the local machine's cores / "
        "shards, a local Ray too; on a Ray cluster: 1 + --env-workers, or 2)",
    )
    parser.add_argument(
        "--gpus-per-shard", type=float, default=None, metavar="G", help="GPUs (or a fraction) each Ray task asks for"
    )
    parser.add_argument(
        "--retries",
        "--max-retries",
        dest="retries",
        type=int,
        default=None,
        metavar="R",
        help="times a shard that dies or stalls is restarted from its newest checkpoint (default 3); "
        "after them the study stops (exit 1), the other shards' work kept, for --resume",
    )
    parser.add_argument(
        "--stall-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"the watchdog: a shard silent for S seconds (no heartbeat; outside a compile) is "
        f"killed, its stacks written to OUT/launch/<i>.log, and restarted like one that "
        f"died (default {STALL_TIMEOUT_S:g}; inf: never)",
    )
    parser.add_argument(
        "--compile-timeout",
        type=float,
        default=None,
        metavar="S",
        help=f"the watchdog's budget for one XLA compile of a shard (default {COMPILE_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--merge",
        default=None,
        metavar="OUT",
        help="merge the finished shards of study OUT into OUT's logs and summary.json",
    )
