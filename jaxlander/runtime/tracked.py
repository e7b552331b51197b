"""What the trackers already hold, read back as their own readers read it: the steps of each
TensorBoard series (`tensorboard_steps`) and the rows of a W&B run's offline transaction logs
(`wandb_rows`). tracking.py compares them with the CSVs on resume.

TensorBoard (EventAccumulator and DirectoryWatcher, mirrored): a run directory's event files are
read in name order, each up to its first torn or corrupt record (a kill -9 tears the last one); a
`SessionLog.START` at step P (tensorboardX's `purge_step`) drops every point read before it at a
step >= P in every series of that directory (file version 2, the one tensorboardX writes).

W&B (wandb 0.31; what `wandb sync` reads): each `run-<id>.wandb` is a LevelDB-style log of
`wandb_internal_pb2.Record`s (a 7-byte header, then 32 KiB blocks of CRC-32-checked records), read
up to its first torn or corrupt record. A `history` record is one `run.log` call: one row of one
table of one agent, found by its `<label>/<table>/env_steps`."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import NamedTuple


def tensorboard_steps(logdir: Path) -> dict:
    """{tag: [step, ...]} of the scalar points TensorBoard shows for the run in `logdir`, each
    series in the order read (empty if there is none)."""
    from tensorboardX.proto import event_pb2

    points: dict = {}
    files = sorted(p for p in Path(logdir).glob("*tfevents*") if p.is_file() and not p.name.endswith(".profile-empty"))
    for path in files:
        for record in _tf_records(path.read_bytes()):
            event = event_pb2.Event.FromString(record)
            if event.HasField("session_log") and event.session_log.status == event_pb2.SessionLog.START:
                points = {tag: [s for s in steps if s < event.step] for tag, steps in points.items()}
            elif event.HasField("summary"):
                for value in event.summary.value:
                    if value.HasField("simple_value"):
                        points.setdefault(value.tag, []).append(event.step)
    return points


def _tf_records(data: bytes):
    """The records of a TFRecord file up to the first torn or corrupt one: each is a little-endian
    uint64 length, its masked CRC-32C, the data and the data's masked CRC-32C."""
    from tensorboardX.record_writer import masked_crc32c

    i = 0
    while i + 12 <= len(data):
        header = data[i : i + 8]
        (n,) = struct.unpack("<Q", header)
        if struct.unpack("<I", data[i + 8 : i + 12])[0] != masked_crc32c(header) or i + 16 + n > len(data):
            return
        record = data[i + 12 : i + 12 + n]
        if struct.unpack("<I", data[i + 12 + n : i + 16 + n])[0] != masked_crc32c(record):
            return
        yield record
        i += 16 + n


_BLOCK, _HEADER = 32768, 7
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4
_TYPE_CRC = {t: zlib.crc32(bytes([t])) for t in (_FULL, _FIRST, _MIDDLE, _LAST)}


class WandbRow(NamedTuple):
    """One row logged to W&B: its agent's label, its table, its env step and its values by column."""

    label: str
    table: str
    env_steps: int
    values: dict


def wandb_rows(run_dir: Path, run_id: str) -> list:
    """The WandbRows logged to W&B run `run_id` that its offline directories under `run_dir/wandb`
    hold, in the order of the directories (by their start time) and of the rows in each."""
    from wandb.proto import wandb_internal_pb2

    rows = []  # a directory's name may end in -1, -2, ... after the id (two started in one second)
    for path in sorted(Path(run_dir, "wandb").glob(f"offline-run-*/run-{run_id}.wandb")):
        for data in _leveldb_records(path.read_bytes()):
            record = wandb_internal_pb2.Record.FromString(data)
            if record.WhichOneof("record_type") != "history":
                continue
            items = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            for key, step in items.items():
                if key.endswith("/env_steps"):
                    name, table, _ = key.rsplit("/", 2)
                    values = {
                        k.rsplit("/", 1)[1]: v
                        for k, v in items.items()
                        if k.startswith(f"{name}/{table}/") and k != key
                    }
                    rows.append(WandbRow(name, table, int(step), values))
    return rows


def wandb_exited(path: Path) -> bool:
    """Whether the W&B transaction log `path` holds its run's exit record (what run.finish() has
    W&B's service write, after finish() returns)."""
    from wandb.proto import wandb_internal_pb2

    data = Path(path).read_bytes() if Path(path).exists() else b""
    return any(
        wandb_internal_pb2.Record.FromString(r).WhichOneof("record_type") == "exit" for r in _leveldb_records(data)
    )


def _leveldb_records(data: bytes):
    """The records of a W&B transaction log up to the first torn or corrupt one (FIRST, MIDDLE and
    LAST pieces joined)."""
    if data[:4] != b":W&B":
        return
    i, pieces = _HEADER, []
    while True:
        left = _BLOCK - i % _BLOCK
        if left < _HEADER:  # a block's tail too short for a header is zero padding
            i += left
        if i + _HEADER > len(data):
            return
        crc, n, kind = struct.unpack("<IHB", data[i : i + _HEADER])
        piece = data[i + _HEADER : i + _HEADER + n]
        if kind not in _TYPE_CRC or len(piece) < n or zlib.crc32(piece, _TYPE_CRC[kind]) != crc:
            return
        i += _HEADER + n
        if kind == _FULL:
            yield piece
        elif kind == _FIRST:
            pieces = [piece]
        elif kind == _MIDDLE:
            pieces.append(piece)
        else:
            yield b"".join(pieces + [piece])
