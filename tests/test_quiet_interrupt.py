"""Ctrl-C and SIGTERM end a command with one line, never a traceback: a terminal sends Ctrl-C to
its whole foreground process group (the Dask worker processes of a campaign too), a job
scheduler may send SIGTERM to the group (``kill -TERM -PGID``) or to the command alone
(``timeout``). Also the store checks a campaign makes before its first flight."""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tiltrotor._config import ConfigError
from tiltrotor.campaign import (
    FLUSH_ROWS,
    Plan,
    Store,
    check_store,
    load_campaign,
    parquet_bytes,
    read_store,
    run_campaign,
    store_columns,
)
from tiltrotor.campaign import runner as cmod
from tiltrotor.campaign import store as smod
from tiltrotor.campaign.plan import DISK_SAFETY

CLI = [sys.executable, "-m", "tiltrotor.cli"]
#: Far more flights than run before the signal (a paper flight takes ~0.5-3 s of wall time): a
#: million, as in issue I7, where such a campaign stored nothing in 150 s and ignored Ctrl-C for
#: 120 s (it must start at once and stop within seconds)
RUNS = 1_000_000
#: Seconds from the signal to the command's exit (I7: 120)
STOP_SECONDS = 15.0
NOISE = ("Traceback", "KeyboardInterrupt", "Exception", "Error")


class _Command:
    """The CLI in a session of its own (its process group, as a terminal's foreground job),
    its output collected as it comes."""

    def __init__(self, args, cwd):
        self.proc = subprocess.Popen(
            [*CLI, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
            cwd=cwd,
            # a suite started in the background inherits an ignored SIGINT, which Python keeps
            # (the command would never see the Ctrl-C): a terminal's foreground job has it
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        self.pgid = self.proc.pid
        self.out, self.err = bytearray(), bytearray()
        self._readers = [
            threading.Thread(target=self._read, args=(s, b), daemon=True)
            for s, b in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))
        ]
        for t in self._readers:
            t.start()

    @staticmethod
    def _read(stream, into):
        while chunk := stream.read1(4096):
            into.extend(chunk)

    def wait_for(self, condition, what: str, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert self.proc.poll() is None, f"ended before {what}: {self.err.decode()[-2000:]}"
            assert time.monotonic() < deadline, f"no {what} within {timeout:g} s"
            time.sleep(0.02)

    def group_processes(self) -> list[int]:
        """The live processes of the command's group (the command and its workers)."""
        pids = []
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    if os.getpgid(int(entry)) == self.pgid and not _zombie(int(entry)):
                        pids.append(int(entry))
                except OSError:
                    pass
        return pids

    def spawned_worker(self) -> bool:
        """Whether a multiprocessing worker process of the command has started."""
        for pid in self.group_processes():
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmdline:
                return True
        return False

    def send(self, sig: int, group: bool) -> None:
        if group:
            os.killpg(self.pgid, sig)
        else:
            self.proc.send_signal(sig)

    def finish(self, timeout: float = 60.0) -> tuple[int, str, str]:
        rc = self.proc.wait(timeout)
        for t in self._readers:
            t.join(10)
        return rc, self.out.decode(), self.err.decode()

    def kill(self) -> None:
        """Whatever is left of the group (after a failed assertion)."""
        try:
            os.killpg(self.pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(30)


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


@pytest.fixture
def command(tmp_path):
    made = []

    def start(*args):
        made.append(_Command([str(a) for a in args], cwd=tmp_path))
        return made[-1]

    yield start
    for c in made:
        c.kill()


def _assert_no_traceback(out: str, err: str) -> None:
    for word in NOISE:
        assert word not in out and word not in err, f"{word!r} printed:\n{err[-3000:]}"


def _assert_group_ended(cmd: _Command, timeout: float = 15.0) -> None:
    """The workers end with the command (none left running its flights)."""
    deadline = time.monotonic() + timeout
    while (left := cmd.group_processes()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"processes of the group still running: {left}"


_INTERRUPTED = re.compile(
    r"tiltrotor: interrupted( by SIGTERM)?: (\d+) of (\d+) rows stored \(resume with --resume\)"
)


def _one_interrupted_line(err: str, sig: int) -> tuple[int, int]:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err[-3000:]}"
    m = _INTERRUPTED.fullmatch(lines[0])
    assert m, lines[0]
    assert bool(m[1]) == (sig == signal.SIGTERM), lines[0]
    return int(m[2]), int(m[3])


# ---------------------------------------------------------------------------------------------
# Campaigns
# ---------------------------------------------------------------------------------------------


# Ctrl-C with two workers; the SIGTERMs with one: a signal reaches one worker as it reaches
# two (the group's, or the command's close), and each worker process costs the suite about
# 5 CPU-seconds to start (its imports and its controller). Ctrl-C to the command alone (not its
# group) is not flown: there the main process stops as on SIGTERM to it alone (sigterm-main:
# its SIGTERM handler raises cli.Terminated, a KeyboardInterrupt, where Ctrl-C raises its own;
# the workers get no signal), and the workers ignore Ctrl-C (sigint-group)
@pytest.mark.parametrize(
    "sig, code, group, workers",
    [
        (signal.SIGINT, 130, True, 2),  # Ctrl-C in a terminal
        (signal.SIGTERM, 143, True, 1),  # kill -TERM -PGID
        (signal.SIGTERM, 143, False, 1),  # timeout(1): the command alone
    ],
    ids=["sigint-group", "sigterm-group", "sigterm-main"],
)
def test_campaign_interrupted_mid_flight(command, tmp_path, design, sig, code, group, workers):
    store = tmp_path / "store"
    cmd = command(
        "campaign", "montecarlo", "--runs", RUNS, "--workers", workers, "--store", store, "--quiet"
    )
    cmd.wait_for(lambda: any(store.glob("part-*.parquet")), "stored row")
    time.sleep(0.5)  # the workers are flying the next ones
    assert len(cmd.group_processes()) > workers, "the workers run in the command's process group"
    t0 = time.monotonic()
    cmd.send(sig, group)
    rc, out, err = cmd.finish()
    stopped = time.monotonic() - t0
    _assert_no_traceback(out, err)
    assert rc == code, err
    assert stopped < STOP_SECONDS, stopped
    stored, total = _one_interrupted_line(err, sig)
    assert total == RUNS
    df = read_store(store)  # what --resume continues
    assert len(df) == stored >= 1
    assert not df.duplicated(["run", "controller"]).any()
    assert df["run"].between(0, RUNS - 1).all() and df["status"].notna().all()
    _assert_group_ended(cmd)


def test_campaign_interrupted_while_its_workers_start(command, tmp_path, design):
    # the workers get Ctrl-C while they import: before the fix, one died of KeyboardInterrupt
    # and the campaign ended with "RuntimeError: Nanny failed to start" and its traceback
    store = tmp_path / "store"
    cmd = command(
        "campaign", "montecarlo", "--runs", RUNS, "--workers", 2, "--store", store, "--quiet"
    )
    cmd.wait_for(cmd.spawned_worker, "worker process")
    cmd.send(signal.SIGINT, group=True)
    rc, out, err = cmd.finish()
    _assert_no_traceback(out, err)
    assert rc == 130, err
    stored, total = _one_interrupted_line(err, signal.SIGINT)
    assert total == RUNS and stored == 0
    assert "dask:" not in out  # it was interrupted before the cluster ran
    _assert_group_ended(cmd)


# ---------------------------------------------------------------------------------------------
# A single flight (no Dask)
# ---------------------------------------------------------------------------------------------


def _steps(err: bytearray) -> int:
    """The closed loop's progress: the last step count of its progress bar."""
    counts = re.findall(rb"\| *(\d+)/\d+ \[", bytes(err))
    return int(counts[-1]) if counts else 0


# Ctrl-C in the Python loop, SIGTERM in the compiled loop (to the command alone, as timeout(1)
# sends it; `run` has no process of its own in its group): each loop catches the
# KeyboardInterrupt the signal raises in the main thread (SIGTERM's handler raises
# cli.Terminated, a KeyboardInterrupt, where Ctrl-C raises its own), and the command words
# the signal (its exit code, " by SIGTERM") whichever loop flew: the other two pairs would fly
# the same code, each a command of about 4 CPU-seconds more
@pytest.mark.parametrize(
    "sig, code, word, loop, duration, group",
    [
        (signal.SIGINT, 130, "", "python", 50.0, True),  # the paper scenario's duration
        (signal.SIGTERM, 143, " by SIGTERM", "compiled", 3600.0, False),
    ],
    ids=["sigint-python", "sigterm-compiled"],
)
def test_run_interrupted_keeps_its_results(
    command, tmp_path, design, sig, code, word, loop, duration, group
):
    import json

    import numpy as np

    from tiltrotor.sim.results import Results

    out_dir = tmp_path / "out"
    # a flight long enough to be interrupted halfway: the Python loop's paper flight, the
    # compiled loop's hour
    cmd = command("run", "--loop", loop, "--duration", duration, "--no-figures", "--out", out_dir)
    cmd.wait_for(lambda: _steps(cmd.err) >= 5, "flown step")
    cmd.send(sig, group=group)
    rc, out, err = cmd.finish()
    _assert_no_traceback(out, err)
    assert rc == code, err
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    m = re.fullmatch(
        rf"tiltrotor: interrupted at t = ([0-9.]+) s{word} \(results so far: (.+)\)", last
    )
    assert m, last
    assert Path(m[2]).samefile(out_dir / "results.nc")
    res = Results.load(m[2])
    assert res.meta["status"] == "interrupted"
    t = res.arrays["t"]
    assert t.size > 1 and 0 < t[-1] < duration and abs(t[-1] - float(m[1])) <= 0.05 * duration
    assert np.isfinite(res["x"]).all()
    assert json.loads((out_dir / "metrics.json").read_text())["status"] == "interrupted"
    assert not list(out_dir.glob("*.tmp"))  # the results written whole


# ---------------------------------------------------------------------------------------------
# The store, checked before the first flight
# ---------------------------------------------------------------------------------------------


def _plan(runs=4):
    campaign, base = load_campaign("montecarlo")
    return Plan(campaign, base, runs=runs)


@pytest.fixture
def nothing_flies(monkeypatch):
    """A campaign that reaches a design or a cluster fails the test."""

    def fail(*args, **kw):
        raise AssertionError("the campaign went on past its store checks")

    monkeypatch.setattr(cmod, "prepare", fail)
    monkeypatch.setattr(cmod, "_cluster", fail)


def _unwritable_paths(tmp_path):
    """Store paths no process can write, root included (chmod bits do not stop root)."""
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    paths = {"under a file": a_file / "store"}
    if Path("/proc/self").is_dir():
        paths["under /proc"] = Path("/proc") / f"tiltrotor-store-{os.getpid()}"
    return paths


def test_unwritable_store_fails_before_any_design(tmp_path, nothing_flies):
    for what, path in _unwritable_paths(tmp_path).items():
        with pytest.raises(ValueError, match=r"^--store: cannot write to ") as info:
            run_campaign(_plan(), path, workers=1, progress=False, log=lambda m: None)
        assert str(path) in str(info.value), what
        assert not path.exists(), what


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory")
def test_read_only_store_fails_before_any_design(tmp_path, nothing_flies):
    plan = _plan()
    empty = tmp_path / "empty"
    empty.mkdir()
    held = tmp_path / "held"  # a store of this campaign, to be resumed
    Store.open(held, plan, ["rms_xy", "max_gamma_dev"], resume=False)
    for path, resume in ((empty, False), (held, True)):
        path.chmod(0o555)
        try:
            with pytest.raises(ValueError, match=r"^--store: cannot write to .*Permission denied"):
                run_campaign(plan, path, workers=1, resume=resume, progress=False, log=print)
        finally:
            path.chmod(0o755)


def test_cli_unwritable_store_is_one_line_and_exit_2(command, tmp_path):
    store = _unwritable_paths(tmp_path)["under a file"]
    cmd = command("campaign", "montecarlo", "--runs", 4, "--workers", 1, "--store", store)
    rc, out, err = cmd.finish(timeout=120)
    assert rc == 2, err
    assert err.strip().splitlines() == [
        f"tiltrotor: error: --store: cannot write to {store} (Not a directory)"
    ]
    assert "designed" not in out and "dask:" not in out  # no design, no cluster, no flight


def test_store_checks_keep_their_messages(tmp_path):
    plan = _plan()
    with pytest.raises(ConfigError, match="is a file, not a campaign store directory"):
        check_store(_unwritable_paths(tmp_path)["under a file"].parent, plan, resume=False)
    held = tmp_path / "held"
    Store.open(held, plan, ["rms_xy", "max_gamma_dev"], resume=False)
    with pytest.raises(ConfigError, match="already holds a campaign"):
        check_store(held, plan, resume=False)
    check_store(held, plan, resume=True)  # its own campaign, to be resumed
    with pytest.raises(ConfigError, match="holds another campaign"):
        check_store(held, Plan(*_other_campaign()), resume=True)


def _other_campaign():
    """The shipped Monte Carlo with another seed (another campaign for its store)."""
    import dataclasses

    campaign, base = load_campaign("montecarlo")
    settings = dataclasses.replace(campaign.campaign, seed=campaign.campaign.seed + 1)
    return dataclasses.replace(campaign, campaign=settings), base


# ---------------------------------------------------------------------------------------------
# The free space
# ---------------------------------------------------------------------------------------------

METRICS = ["rms_xy", "max_gamma_dev", *(f"m{k}" for k in range(38))]


def test_parquet_estimate_against_written_parts(tmp_path):
    """The estimate against the parts the store writes, in FLUSH_ROWS batches, of rows of
    random (incompressible) values: within a few percent; and reproducible."""
    import numpy as np

    plan = _plan()
    columns = store_columns(plan, METRICS)
    store = Store.open(tmp_path / "s", plan, METRICS, resume=False)
    rng = np.random.default_rng(3)
    rows = 2 * FLUSH_ROWS + 137
    batch = []
    for i in range(rows):
        row = {c: float(rng.random()) for c in columns}
        row.update(run=i, controller="tube", grid_point=0, seed=int(rng.integers(2**62)))
        row.update(status="completed", message="", success=bool(i % 2), loop="compiled")
        batch.append(row)
        if len(batch) == FLUSH_ROWS or i == rows - 1:
            store.append(batch)
            batch = []
    written = sum(p.stat().st_size for p in (tmp_path / "s").glob("part-*.parquet"))
    estimate = parquet_bytes(columns, ["tube"], rows)
    assert abs(estimate - written) <= 0.05 * written, (estimate, written)
    assert parquet_bytes(columns, ["tube"], rows) == estimate
    assert len(read_store(tmp_path / "s")) == rows


def test_too_little_free_space_is_refused_before_the_cluster(tmp_path, monkeypatch):
    plan = _plan(runs=5000)
    prepared = cmod.Prepared(designs={}, design_keys={}, artifacts={}, metric_names=METRICS)
    monkeypatch.setattr(cmod, "prepare", lambda plan, log: prepared)

    def no_cluster(*args, **kw):
        raise AssertionError("the cluster started")

    monkeypatch.setattr(cmod, "_cluster", no_cluster)
    need = DISK_SAFETY * parquet_bytes(store_columns(plan, METRICS), ["tube"], 5000)
    monkeypatch.setattr(smod, "_free_bytes", lambda path: int(need * 0.9))
    with pytest.raises(ConfigError, match=r"^--store: .* free; the 5000 rows to run need about"):
        run_campaign(plan, tmp_path / "s", workers=1, progress=False, log=lambda m: None)
    # just enough: the campaign goes on (to the cluster)
    monkeypatch.setattr(smod, "_free_bytes", lambda path: int(need) + 1)
    with pytest.raises(AssertionError, match="the cluster started"):
        run_campaign(plan, tmp_path / "s", workers=1, progress=False, log=lambda m: None)
