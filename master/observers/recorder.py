"""The recorder: one MCAP file and one Parquet table of a run, written by two writer processes.

* ``result.mcap``: one channel per recorded instance (and ``/signals``), protobuf messages whose
  field names are the variable names (Foxglove message paths address them: ``/tyre_l.fz``), the
  units in each channel's metadata, timestamps = simulation time; messages are written in time
  order across the channels, so chunks do not overlap (master/observers/mcapfile.py).  Metadata
  records: the scenario as run, the FMUs, the run settings, provenance, and the final status.
* ``result.parquet``: an ``instance.variable`` column per recorded variable and a ``time``
  column; each field carries its unit and description as metadata.
* ``result.journal`` while the run lasts: every block as an Arrow IPC record batch, flushed as it
  is written (at least every 0.25 s of wall time).  If every process of the run is killed (a batch
  scheduler, the OOM killer), the MCAP and Parquet files are torn but the journal holds everything
  up to the last block, readable as it is; ``abscosim recover RUN`` rebuilds both files from it.
  A run that closes its files (completed, failed or interrupted) removes the journal.

Blocks go through shared memory to two writer processes, one for the MCAP file and one for the
Parquet file and the journal, which encode and write them on the other core while the loop goes on
and, after the run, finish their last blocks at once on both cores.  The writers ignore Ctrl-C and
close their files when told, or when the master process disappears, so a run that stops early
leaves them closed and readable; the recorder removes the journal once both have closed theirs.
If a writer dies, the next block handed over raises RecorderError.
"""
from __future__ import annotations

import mmap
import multiprocessing
import os
import pickle
import queue
import signal
import time
from pathlib import Path

import numpy as np

from .base import RunInfo

MCAP_NAME, PARQUET_NAME, JOURNAL_NAME = "result.mcap", "result.parquet", "result.journal"
PUT_TIMEOUT = 1.0   # s: a writer that takes no block for this long is checked for life
# Blocks reach the writers through shared memory: N_SLOTS slots of SLOT_BYTES (pages are only used when
# touched), reused in turn once both writers are done with them; a larger block goes through the pipe.
N_SLOTS, SLOT_BYTES = 3, 32 << 20
WRITER_NICE = 10   # the writers' scheduling priority below the master's


class RecorderError(OSError):
    """A writer process died or failed; the files hold what was written before."""


class _ParentGone(Exception):
    pass


_WRITER = {"waiting": False, "stop": False}  # state of a writer process (set in the child only)


def _parent_gone(signum, frame):
    """SIGTERM in the writer: leave a blocking wait at once, but never cut a block in half."""
    _WRITER["stop"] = True
    if _WRITER["waiting"]:
        raise _ParentGone


def _die_with_parent() -> None:
    """Ask Linux to send this process SIGTERM when its parent dies (prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # elsewhere the writer notices the parent is gone at its next poll


def mcap_field(name: str) -> str:
    """A variable name as a Foxglove message path can address it ([a-zA-Z0-9_]+)."""
    return "".join(c if c.isalnum() or c == "_" else "_" for c in name)


class Recorder:
    """Observer that writes result.mcap and result.parquet (``formats``) into a run folder.

    The files are written by writer processes, one for the MCAP file and one for the Parquet file
    and the journal, so that after the run both finish at once on two cores; or in this process
    (``inline``, and always inside a daemonic process such as a pool worker, which may not start
    children)."""

    def __init__(self, out_dir: Path, formats=("mcap", "parquet"), inline: bool = False):
        self.out_dir = Path(out_dir)
        self.mcap_path = self.out_dir / MCAP_NAME if "mcap" in formats else None
        self.parquet_path = self.out_dir / PARQUET_NAME if "parquet" in formats else None
        self.journal_path = self.out_dir / JOURNAL_NAME
        self.inline = inline or multiprocessing.current_process().daemon
        self.rows = 0
        self._writer = None
        self._procs = []   # per writer process: (process, queue, semaphore of free slots, event: files closed)
        if not self.inline:
            # started now, before the FMUs load: they import pyarrow meanwhile, and wait for start()
            ctx = multiprocessing.get_context("fork")
            self._slots = mmap.mmap(-1, N_SLOTS * SLOT_BYTES)  # anonymous and shared with the forked writers
            self._next_slot = 0
            # blocks handed to every writer so far: a writer writes a block only once it is counted here, so
            # a master killed between two hand-overs leaves both files with the same blocks
            self._committed, self._blocks = ctx.RawValue("q", 0), 0
            # the files each writer writes (mcap, parquet, journal): the journal beside the Parquet file
            self._parts = [p for p in ((self.mcap_path, None, None), (None, self.parquet_path, self.journal_path))
                           if p[0] or p[1]]
            if len(self._parts) == 1:
                self._parts = [(self.mcap_path, self.parquet_path, self.journal_path)]
            for k in range(len(self._parts)):
                q, free, closed = ctx.Queue(maxsize=64), ctx.Semaphore(N_SLOTS), ctx.Event()
                self._procs.append((ctx.Process(target=self._writer_main, args=(os.getpid(), k, q, free, closed),
                                                name=f"abscosim-recorder-{k}", daemon=False), q, free, closed))
            for proc, *_ in self._procs:
                proc.start()

    # -- observer interface --
    def start(self, info: RunInfo) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if self.inline:
            self._writer = _Writer(info, self.mcap_path, self.parquet_path, self.journal_path)
            return
        for _, q, *_ in self._procs:
            q.put(("start", info.to_json()))
        self._check_alive()

    def block(self, t: np.ndarray, reals: np.ndarray, ints: np.ndarray) -> None:
        if self._writer is not None:
            self._writer.write(t, reals, ints)
            self.rows += len(t)
            return
        n = len(t)
        if t.nbytes + reals.nbytes + ints.nbytes <= SLOT_BYTES:
            for _, _, free, _ in self._procs:  # the next slot, once every writer is done with it
                while not free.acquire(timeout=PUT_TIMEOUT):
                    self._check_alive()
            k, self._next_slot = self._next_slot, (self._next_slot + 1) % N_SLOTS
            for a, b in zip(_slot_arrays(self._slots, k, n, reals.shape[1], ints.shape[1]), (t, reals, ints)):
                a[...] = b
            msg = ("slot", k, n, reals.shape[1], ints.shape[1])
        else:
            msg = ("block", t.copy(), reals.copy(), ints.copy())
        for _, q, *_ in self._procs:
            while True:
                try:
                    q.put(msg, timeout=PUT_TIMEOUT)
                    break
                except queue.Full:
                    self._check_alive()
        self._blocks += 1
        self._committed.value = self._blocks
        self._check_alive()
        self.rows += n

    def _check_alive(self) -> None:
        for proc, *_ in self._procs:
            if not proc.is_alive():
                code = proc.exitcode
                self._stop_writers()
                raise RecorderError(f"a recorder process died (exit code {code}); {self.mcap_path} and "
                                    f"{self.parquet_path} hold what was written before")

    def _stop_writers(self) -> None:
        procs, self._procs = self._procs, []
        for proc, q, *_ in procs:
            try:  # a writer never started closes nothing and writes no files
                q.put(("finish", "failed", "another recorder process died"), timeout=1.0)
            except queue.Full:
                proc.terminate()
        for proc, *_ in procs:
            proc.join()

    def finish(self, status: str, message: str = "") -> None:
        if self._writer is not None:
            w, self._writer = self._writer, None
            w.close(status, message)
            self.journal_path.unlink(missing_ok=True)  # both files are whole: the journal is not needed
            return
        if not self._procs:
            return
        procs, self._procs = self._procs, []
        for proc, q, *_ in procs:
            try:  # a writer never started closes nothing and writes no files
                q.put(("finish", status, message), timeout=5.0)
            except queue.Full:
                proc.terminate()
        # done when every writer has closed its files (its exit is not awaited: multiprocessing reaps it)
        failed = []
        for proc, _, _, closed in procs:
            while not closed.wait(0.05):
                if not proc.is_alive():
                    proc.join()
                    failed.append(proc.exitcode)
                    break
        if failed:
            raise RecorderError(f"the recorder failed writing {self.mcap_path} / {self.parquet_path} "
                                f"(exit codes {failed})")
        self.journal_path.unlink(missing_ok=True)  # both files are whole: the journal is not needed

    # ---- a writer process ----
    def _writer_main(self, parent: int, part: int, q, free, closed) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the master decides when to stop
        signal.signal(signal.SIGTERM, _parent_gone)
        _die_with_parent()
        try:  # background work: where the writers and the stepping loop share a core, the loop goes first
            os.nice(WRITER_NICE)
        except OSError:
            pass
        import pyarrow.parquet  # noqa: F401  (imported while the master loads the FMUs)
        import zstandard  # noqa: F401
        w, told, blocks = None, False, 0
        status, message = "failed", "the master process ended without closing the recording"

        def gone() -> bool:
            return os.getppid() != parent or _WRITER["stop"]

        try:
            while True:
                # once the master is gone, the blocks still queued are written, then the files closed
                try:
                    _WRITER["waiting"] = not gone()
                    msg = q.get(timeout=0.05 if gone() else 1.0)
                except queue.Empty:
                    if gone():
                        break
                    continue
                except _ParentGone:
                    continue
                except (EOFError, OSError, ValueError, pickle.UnpicklingError):
                    break  # the torn last message of a killed master
                finally:
                    _WRITER["waiting"] = False
                if msg[0] == "start":
                    w = _Writer(RunInfo.from_json(msg[1]), *self._parts[part])
                elif msg[0] in ("slot", "block"):
                    while self._committed.value <= blocks:  # not yet handed to every writer
                        if gone():
                            raise _ParentGone
                        time.sleep(0.0002)
                    if msg[0] == "slot":
                        w.write(*_slot_arrays(self._slots, *msg[1:]))  # its files get the whole block
                        free.release()
                    else:
                        w.write(*msg[1:])
                    blocks += 1
                else:
                    status, message = msg[1], msg[2]
                    told = True
                    break
        except _ParentGone:
            pass  # killed master: the block it had not handed to every writer is left out of both files
        finally:
            if w is not None:
                w.close(status, message)
            if told:  # closed when told to: not after an error (the process then exits non-zero)
                closed.set()


def _slot_arrays(slots: mmap.mmap, k: int, n: int, nr: int, ni: int):
    """The times, reals and ints of an n-row block in shared-memory slot k (views, no copies)."""
    base = k * SLOT_BYTES
    t = np.frombuffer(slots, dtype=np.float64, count=n, offset=base)
    r = np.frombuffer(slots, dtype=np.float64, count=n * nr, offset=base + 8 * n).reshape(n, nr)
    i = np.frombuffer(slots, dtype=np.int32, count=n * ni, offset=base + 8 * n * (1 + nr)).reshape(n, ni)
    return t, r, i


class _Writer:
    """Encodes blocks into its files (in a writer process, or in the master when inline)."""

    def __init__(self, info: RunInfo, mcap_path: Path | None, parquet_path: Path | None,
                 journal_path: Path | None = None):
        import pyarrow as pa
        import pyarrow.parquet as pq
        self.pa = pa
        fields = [pa.field("time", pa.float64(), metadata={"unit": "s", "description": "simulation time"})]
        reals, ints = info.real_columns, info.int_columns
        for ch, v in reals:
            fields.append(pa.field(f"{ch.name}.{v.name}", pa.float64(),
                                   metadata={"unit": v.unit, "description": v.description, "role": v.role}))
        for ch, v in ints:
            fields.append(pa.field(f"{ch.name}.{v.name}", pa.bool_() if v.type == "Boolean" else pa.int32(),
                                   metadata={"unit": v.unit, "description": v.description, "role": v.role}))
        self.schema = pa.schema(fields, metadata={"abscosim.run_info": info.to_json()})
        self.bool_cols = [v.type == "Boolean" for _, v in ints]
        self.journal_path = journal_path
        self.journal = None
        if journal_path is not None:
            self.jsink = pa.OSFile(str(journal_path), "wb")
            self.journal = pa.ipc.new_stream(self.jsink, self.schema)
        # no dictionaries and no statistics: 5x faster on columns of doubles, and no larger
        self.pq = pq.ParquetWriter(parquet_path, self.schema, use_dictionary=False, write_statistics=False) \
            if parquet_path else None
        self.mcap = None
        if not mcap_path:
            return
        from .mcapfile import McapBlockWriter
        # per channel: where each of its variables is in the block (reals or ints, column)
        real_at = {(c.name, v.name): k for k, (c, v) in enumerate(reals)}
        int_at = {(c.name, v.name): k for k, (c, v) in enumerate(ints)}
        self.layout = [[(("r", real_at[(ch.name, v.name)]) if v.type == "Real" else
                         ("i", int_at[(ch.name, v.name)], v.type == "Boolean")) for v in ch.variables]
                       for ch in info.channels]
        self.mcap = McapBlockWriter(mcap_path, [(ch.name, [(mcap_field(v.name), v.type, v.unit) for v in ch.variables])
                                                for ch in info.channels])
        for name, data in info.metadata.items():
            self.mcap.add_metadata(name, {str(a): str(b) for a, b in data.items()})

    def write(self, t: np.ndarray, r: np.ndarray, i: np.ndarray) -> None:
        if self.journal is not None or self.pq is not None:
            self._write_arrow(t, r, i)
        if self.mcap is None:
            return
        cols = [[r[:, x[1]] if x[0] == "r" else (i[:, x[1]] != 0 if x[2] else i[:, x[1]]) for x in lay]
                for lay in self.layout]
        self.mcap.write_block(t, cols)

    def _write_arrow(self, t: np.ndarray, r: np.ndarray, i: np.ndarray) -> None:
        pa = self.pa
        n = len(t)
        # arrays from their buffers: no per-column conversion (and pa.array would import pandas)
        rt = np.ascontiguousarray(r.T)
        it = np.ascontiguousarray(i.T)
        cols = [pa.Array.from_buffers(pa.float64(), n, [None, pa.py_buffer(np.ascontiguousarray(t, dtype=float))])]
        cols += [pa.Array.from_buffers(pa.float64(), n, [None, pa.py_buffer(rt[k])]) for k in range(len(rt))]
        for k, b in enumerate(self.bool_cols):
            if b:
                bits = np.packbits(it[k] != 0, bitorder="little")
                cols.append(pa.Array.from_buffers(pa.bool_(), n, [None, pa.py_buffer(bits)]))
            else:
                cols.append(pa.Array.from_buffers(pa.int32(), n, [None, pa.py_buffer(it[k])]))
        batch = pa.RecordBatch.from_arrays(cols, schema=self.schema)
        if self.journal is not None:  # first: what a killed run keeps
            self.journal.write_batch(batch)
            self.jsink.flush()
        if self.pq is not None:
            self.pq.write_batch(batch)

    def close(self, status: str, message: str) -> None:
        try:
            if self.pq is not None:
                self.pq.close()
            if self.mcap is not None:
                self.mcap.add_metadata("status", {"status": status, "message": message})
                self.mcap.finish()
        finally:
            if self.journal is not None:  # removed by the recorder once every file is closed
                self.journal.close()
                self.jsink.close()


def read_journal(path: Path):
    """Every whole record batch of a journal (a torn last one is left out): (RunInfo, pyarrow.Table)."""
    import pyarrow as pa
    batches, schema = [], None
    with pa.OSFile(str(path), "rb") as f:
        try:
            reader = pa.ipc.open_stream(f)
        except pa.ArrowInvalid:
            raise RecorderError(f"{path}: no readable journal (the run stopped before its first block)") from None
        schema = reader.schema
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                break
            except (pa.ArrowInvalid, OSError):
                break  # the torn end of a killed run
    info = RunInfo.from_json(schema.metadata[b"abscosim.run_info"].decode())
    return info, pa.Table.from_batches(batches, schema=schema)


def recover(run_dir: Path) -> tuple[int, float]:
    """Rebuild result.mcap and result.parquet of a killed run from its journal; (rows, last time)."""
    run_dir = Path(run_dir)
    info, table = read_journal(run_dir / JOURNAL_NAME)
    w = _Writer(info, run_dir / MCAP_NAME, run_dir / PARQUET_NAME)
    t = table.column("time").to_numpy()
    names = table.column_names
    reals = [f"{c.name}.{v.name}" for c, v in info.real_columns]
    ints = [f"{c.name}.{v.name}" for c, v in info.int_columns]
    r = np.column_stack([table.column(n).to_numpy() for n in reals]) if reals else np.zeros((len(t), 0))
    i = np.column_stack([table.column(n).to_numpy().astype(np.int32) for n in ints]) if ints else \
        np.zeros((len(t), 0), dtype=np.int32)
    assert names[0] == "time"
    for k in range(0, len(t), 2000):
        w.write(t[k:k + 2000], r[k:k + 2000], i[k:k + 2000])
    w.close("recovered", f"rebuilt from {JOURNAL_NAME} by abscosim recover: {len(t)} samples")
    (run_dir / JOURNAL_NAME).unlink()
    return len(t), float(t[-1]) if len(t) else float("nan")
