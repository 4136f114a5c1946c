"""The campaign store: a Parquet directory of one row per (run, controller), its manifest,
its parts written atomically and compacted, and the checks before a campaign writes to it."""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from .._config import ConfigError
from .plan import (
    DISK_SAFETY,
    FLUSH_ROWS,
    KEY_COLUMNS,
    MANIFEST,
    SOURCES_KEY,
    STATUS_COLUMNS,
    TIMING_COLUMNS,
    TRAJECTORIES,
    Plan,
)

# ---------------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------------


class Store:
    """A directory of Parquet files plus ``_campaign.json``."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns

    @classmethod
    def open(
        cls, path: str | Path, plan: Plan, metric_names, resume: bool, check_only: bool = False
    ) -> Store | None:
        """Open (``resume``) or create the store of ``plan``; with ``check_only`` only the checks
        run and nothing is written (returns None for a store still to be created)."""
        path = Path(path)
        desc = plan.description()
        digest = _digest(desc)
        columns = store_columns(plan, metric_names)
        for key in plan.campaign.campaign.success:
            if key not in metric_names:
                raise ConfigError(
                    f"campaign.success.{key}: not a metric (metrics: {', '.join(metric_names)})"
                )
        old = cls._held(path, digest, resume)
        if old is not None:
            store = cls(path, old["columns"])
            store.repair()
            return store
        if check_only:
            return None
        path.mkdir(parents=True, exist_ok=True)
        from ..sim.results import git_revision, package_versions

        record = {
            "digest": digest,
            "description": desc,
            "columns": columns,
            "parameter_columns": plan.columns,
            "metric_columns": list(metric_names),
            "timing_columns": list(TIMING_COLUMNS),
            "success": dict(plan.campaign.campaign.success),
            "grid": {p: pts.tolist() for p, pts in plan.axes},
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "versions": package_versions(),
            "git_revision": git_revision(),
        }
        tmp = path / f".{MANIFEST}.{uuid.uuid4().hex}.tmp"
        tmp.write_text(json.dumps(record, indent=1, allow_nan=False))
        os.replace(tmp, path / MANIFEST)
        return cls(path, columns)

    @staticmethod
    def _held(path: Path, digest: str, resume: bool) -> dict | None:
        """The manifest of the campaign ``path`` holds (``resume`` and the same ``digest``), or
        None for an absent or empty directory; anything else is a ConfigError."""
        if (path / MANIFEST).exists():
            if not resume:
                raise ConfigError(
                    f"--store: {path} already holds a campaign (use --resume to continue it, "
                    "or another --store)"
                )
            old = read_manifest(path)
            if old.get("digest") != digest:
                raise ConfigError(
                    f"--store: {path} holds another campaign (its campaign file, scenario, "
                    "vehicle or controllers differ); use another --store"
                )
            return old
        if path.exists() and not path.is_dir():
            raise ConfigError(f"--store: {path} is a file, not a campaign store directory")
        if path.exists() and any(path.iterdir()):
            raise ConfigError(f"--store: {path} exists and is not a campaign store")
        return None

    def schema(self):
        import pyarrow as pa

        types = {
            "run": pa.int64(),
            "controller": pa.string(),
            "grid_point": pa.int64(),
            "seed": pa.int64(),
            "status": pa.string(),
            "message": pa.string(),
            "success": pa.bool_(),
            "loop": pa.string(),
        }
        return pa.schema([(c, types.get(c, pa.float64())) for c in self.columns])

    def done(self) -> set[tuple[int, str]]:
        df = read_store(self.path)
        return set(zip(df["run"].tolist(), df["controller"].tolist(), strict=True))

    def append(self, rows: list[dict]) -> None:
        """Write ``rows`` as one new Parquet file (atomically: a kill leaves it whole or
        absent)."""
        import pyarrow as pa

        if not rows:
            return
        table = pa.Table.from_pylist(
            [{c: r.get(c) for c in self.columns} for r in rows], schema=self.schema()
        )
        self._write(table)

    def _write(self, table, sources=()) -> Path:
        import pyarrow.parquet as pq

        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        if sources:
            meta = {SOURCES_KEY: json.dumps(sorted(sources)).encode()}
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
        tmp = self.path / f".{name}.tmp"
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.path / name)
        except BaseException:  # Ctrl-C while writing: no half file left behind
            tmp.unlink(missing_ok=True)
            raise
        return self.path / name

    def compact(self) -> None:
        """Merge the part files into one: the new file lists its sources, which are deleted
        after it is in place (a kill in between is repaired by :meth:`repair`)."""
        import pyarrow.parquet as pq

        parts = sorted(self.path.glob("part-*.parquet"))
        if len(parts) < 2:
            return
        table = pq.ParquetDataset(parts).read()
        self._write(table, [p.name for p in parts])
        for p in parts:
            p.unlink(missing_ok=True)

    def repair(self) -> None:
        """Delete the parts a compacted file already holds (left by a kill during
        :meth:`compact`)."""
        live = set(_live_parts(self.path))
        for p in self.path.glob("part-*.parquet"):
            if p not in live:
                p.unlink(missing_ok=True)


def _digest(description: dict) -> str:
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()


def store_columns(plan: Plan, metric_names) -> list[str]:
    """The columns of ``plan``'s rows, in their order in the store (``draws`` after the
    sampled values with ``campaign.feasible_starts``)."""
    draws = ["draws"] if plan.campaign.campaign.feasible_starts else []
    return list(KEY_COLUMNS) + plan.columns + draws + list(STATUS_COLUMNS) + list(metric_names)


def check_store(store: str | Path, plan: Plan, resume: bool) -> None:
    """At once, before any design or flight: ``store`` is a directory this process can write
    or can create (nothing is created yet: a campaign that fails before its first row leaves
    no store; a path under a file, in ``/proc``, on a read-only file system or without write
    permission is refused) that holds nothing or, with ``resume``, this campaign. A ConfigError
    (or a PathError) names ``--store``."""
    from .._paths import PathError, check_writable_dir

    store = Path(store)
    if store.exists() and not store.is_dir():
        raise ConfigError(f"--store: {store} is a file, not a campaign store directory")
    Store._held(store, _digest(plan.description()), resume)
    if store.exists():
        check_writable_dir(store, "--store")
        if plan.campaign.campaign.trajectories and (store / TRAJECTORIES).exists():
            check_writable_dir(store / TRAJECTORIES, "--store")
        return
    parent = store.absolute().parent
    while not parent.exists() and not parent.is_symlink():
        parent = parent.parent
    try:
        if not parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
        with tempfile.TemporaryFile(dir=parent):  # what creating the store needs, unnamed
            pass
    except OSError as exc:
        raise PathError(f"--store: cannot write to {store} ({exc.strerror or exc})") from None


def parquet_bytes(columns: list[str], controllers, rows: int) -> float:
    """Bytes ``rows`` rows take as Parquet parts of at most :data:`FLUSH_ROWS` rows: each row's
    values and each part's own (footer, column statistics), measured by writing rows of the
    store's schema in memory. The values are random (incompressible: an upper bound on the
    data; a real row, with counts and zeros, compresses further). It counts the fewest parts;
    a campaign of slow flights writes more (one per :data:`FLUSH_SECONDS`), each adding its
    footer."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = Store(Path("."), columns).schema()
    text = {"controller": max(controllers, key=len), "status": "completed", "loop": "compiled"}
    rng = np.random.default_rng(0)

    def size(n: int) -> int:
        arrays = []
        for f in schema:
            if pa.types.is_floating(f.type):
                arrays.append(pa.array(rng.random(n), f.type))
            elif pa.types.is_integer(f.type):
                arrays.append(pa.array(rng.integers(0, 2**62, n), f.type))
            elif pa.types.is_boolean(f.type):
                arrays.append(pa.array(rng.random(n) < 0.5, f.type))
            else:
                arrays.append(pa.array([text.get(f.name, "")] * n, f.type))
        sink = pa.BufferOutputStream()
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), sink)
        return sink.getvalue().size

    one, full = size(1), size(FLUSH_ROWS)
    per_row = (full - one) / (FLUSH_ROWS - 1)
    per_part = one - per_row
    return rows * per_row + math.ceil(rows / FLUSH_ROWS) * per_part


def _free_bytes(path: Path) -> int:
    """Free bytes of the file system ``path`` is (or will be created) on."""
    import shutil

    path = Path(path).absolute()
    while not path.exists():
        path = path.parent
    return shutil.disk_usage(path).free


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError  # unreachable


def check_disk_space(
    store: Path, columns: list[str], controllers, rows: int, trajectory_bytes: float = 0.0
) -> None:
    """Refuse, before the first flight, a campaign whose rows cannot fit the free space of the
    store's file system: :func:`parquet_bytes` times :data:`DISK_SAFETY` (the final compaction
    writes the merged file before it deletes the parts), plus ``trajectory_bytes`` [B] per row
    when the campaign keeps trajectories (one NetCDF file each). A ConfigError names
    ``--store``, the space needed and the space free."""
    rows_bytes = parquet_bytes(columns, controllers, rows)
    need = DISK_SAFETY * rows_bytes + rows * trajectory_bytes
    free = _free_bytes(store)
    if need > free:
        traj = f" and {_size(trajectory_bytes)} per trajectory" if trajectory_bytes else ""
        raise ConfigError(
            f"--store: {store} has {_size(free)} free; the {rows} rows to run need about "
            f"{_size(need)} ({_size(rows_bytes / rows)} per row, {DISK_SAFETY:g} times for the "
            f"final compaction{traj}); free some space or choose another --store"
        )


#: What every manifest holds (``_campaign.json``), and every row.
MANIFEST_KEYS = ("digest", "description", "columns", "parameter_columns", "metric_columns")
ROW_COLUMNS = ("run", "controller", "grid_point", "status", "success")
_REPAIR = "move it out of the store, then `tiltrotor campaign ... --resume` flies its rows again"


def read_manifest(path: str | Path) -> dict:
    """The validated ``_campaign.json`` of the store ``path``; a ConfigError (one line) names
    the file and what is wrong with it."""
    path = Path(path)
    manifest = path / MANIFEST
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{path}: a file, not a campaign store (a directory)")
    if not manifest.exists():
        raise ConfigError(f"{path}: not a campaign store (no {MANIFEST})")
    again = "restore it, or run the campaign again into a new --store"
    try:
        meta = json.loads(manifest.read_bytes().decode("utf-8"))
    except IsADirectoryError:
        raise ConfigError(f"{manifest}: a directory, not the store's description") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{manifest}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
            f"{exc.start}): the store's description is damaged; {again}"
        ) from None
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{manifest}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}): "
            f"the store's description is damaged; {again}"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{manifest}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"{manifest}: expected a JSON object, got {type(meta).__name__}; {again}")
    for key in MANIFEST_KEYS:
        if key not in meta:
            raise ConfigError(
                f"{manifest}: no {key!r} entry (damaged or not written by tiltrotor); {again}"
            )
    if not isinstance(meta["columns"], list) or not all(
        isinstance(c, str) for c in meta["columns"]
    ):
        raise ConfigError(f"{manifest}: 'columns' must be a list of names; {again}")
    desc = meta["description"]
    if not isinstance(desc, dict) or not isinstance(desc.get("controllers"), dict):
        raise ConfigError(f"{manifest}: no 'description.controllers' entry; {again}")
    return meta


def _part_schema(part: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(part)
    except (pa.ArrowException, OSError) as exc:
        raise ConfigError(
            f"{part}: not a readable Parquet file ({' '.join(str(exc).split())[:120]}); {_REPAIR}"
        ) from None
    missing = [c for c in ROW_COLUMNS if c not in schema.names]
    if missing:
        raise ConfigError(f"{part}: no column {missing[0]!r} (not a part of this store); {_REPAIR}")
    return schema


def _live_parts(path: Path) -> list[Path]:
    """The part files, without those a compacted file already holds (a kill during
    :meth:`Store.compact` leaves both until :meth:`Store.repair`); each one checked."""
    parts = sorted(path.glob("part-*.parquet"))
    merged: set[str] = set()
    for p in parts:
        meta = _part_schema(p).metadata or {}
        if SOURCES_KEY in meta:
            try:
                merged.update(json.loads(meta[SOURCES_KEY]))
            except (ValueError, TypeError):
                raise ConfigError(f"{p}: damaged compaction record; {_REPAIR}") from None
    return [p for p in parts if p.name not in merged]


def read_store(path: str | Path):
    """The store as a :class:`pandas.DataFrame`, one row per (run, controller), sorted by run;
    ``df.attrs["campaign"]`` holds the manifest. Every reader of a store comes here: a damaged
    manifest or part is a ConfigError naming the file and how to repair it."""
    import pandas as pd
    import pyarrow as pa

    path = Path(path)
    meta = read_manifest(path)
    parts = _live_parts(path)
    if not parts:
        df = pd.DataFrame({c: [] for c in meta["columns"]})
    else:
        import pyarrow.parquet as pq

        try:
            df = pq.ParquetDataset(parts).read().to_pandas()
        except (pa.ArrowException, OSError) as exc:
            raise ConfigError(
                f"{path}: its part files do not read together "
                f"({' '.join(str(exc).split())[:160]}); {_REPAIR.replace('it', 'the odd part')}"
            ) from None
    order = {c: k for k, c in enumerate(meta["description"]["controllers"])}
    df = df.assign(_order=df["controller"].map(order))
    df = df.sort_values(["run", "_order"], kind="stable").drop(columns="_order")
    df = df.reset_index(drop=True)
    df.attrs["campaign"] = meta
    df.attrs["store"] = str(path)
    return df
