"""A run's frames: gathered from the simulation, then written, here or in a second process.

A frame is every file a run writes at a frame time: the particles, the surface, the cell
fields and the solids (``frames/*_NNNN.vtu``), the ParaView collection, the history row and
the checkpoint. :func:`gather` reads what they need from the simulation into plain arrays
(the only part that touches Taichi); :func:`write` writes them, in that order, so a
checkpoint on disk never names a frame whose files are not whole.

:class:`FrameWriter` writes the frames in the order they come, either in the run's own
process or, where the machine has a second core, in a writer process beside it (the files
are the same, byte for byte): the zlib compression of the particles, the marching cubes of
the surface and the file writes, 6-17 % of a paper run's time, then run on the core the
stress solve leaves idle. One frame at a time is on its way: the run waits for the writer
only if it is still on the frame before when the next one is ready, and at the run's end. Nothing is lost on a crash: a run that fails or is interrupted
waits for the frames it gathered (the writer ignores Ctrl-C); a run killed outright leaves
the writer to finish what it was sent; if the writer process dies, the run writes the
frames it had sent itself and goes on without it.

The writer process (``python -c 'from taichi_vp.frames import serve; serve()'``) is started
by the first run that needs it and serves every later run of the same process (a sweep, a
test session); it holds nothing between frames but its imported modules.
"""

import atexit
import dataclasses
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import time
import traceback

import numpy as np

from .output import (History, save_checkpoint, write_cell_fields, write_particles, write_pvd,
                     write_surface, write_triangles)

@dataclasses.dataclass
class Frame:
    """Everything one frame writes, as numpy arrays and numbers (picklable)."""
    frame: int
    out: str                        # the run's directory (frames/ inside)
    positions: np.ndarray
    velocities: np.ndarray
    fields: dict                    # Simulation.cell_fields()
    origin: np.ndarray
    h: float
    symmetry: tuple
    box: np.ndarray
    phi: "np.ndarray | None"        # None: no surface frames
    solids: "tuple | None"          # (points, triangles, solid index) or None
    with_solids: bool               # the scene has solids and writes their surfaces
    parts: tuple                    # the collection's parts
    frame_time: tuple               # (frame_dt, n_frames, t_end): the time of frame k
    history: "History | None"
    row: dict
    state: dict                     # Simulation.state(), the checkpoint


def gather(sim, frame: int, out: str, surfaces: bool, parts, n_frames: int,
           history: "History | None", row: dict) -> Frame:
    """Read frame ``frame`` of ``sim`` (what :func:`write` writes into ``out``)."""
    from .output import solids_arrays

    sc = sim.scene
    with_solids = bool(surfaces and sc.solids)
    return Frame(frame=frame, out=out, positions=sim.positions(),
                 velocities=sim.velocities(), fields=sim.cell_fields(),
                 origin=np.array(sim.window_origin(), dtype=float), h=float(sim.h),
                 symmetry=tuple(sc.symmetry), box=np.array(sc.box, dtype=float),
                 phi=sim.phi() if surfaces else None,
                 solids=solids_arrays(sc.solids, sim.t, sim.h, sc.symmetry, sc.box)
                 if with_solids else None,
                 with_solids=with_solids, parts=tuple(parts),
                 frame_time=(float(sc.frame_dt), int(n_frames), float(sc.t_end)),
                 history=history, row=dict(row), state=sim.state())


def write(f: Frame) -> None:
    """Write frame ``f``: its frame files, the collection up to it, its history row, then
    the checkpoint."""
    frames_dir = os.path.join(f.out, "frames")
    name = lambda part, k: os.path.join(frames_dir, f"{part}_{k:04d}.vtu")  # noqa: E731
    write_particles(name("particles", f.frame), f.positions, f.velocities)
    if f.phi is not None:
        write_surface(name("surface", f.frame), f.phi, f.origin, f.h,
                      {"speed_m_s": f.fields["speed_m_s"],
                       "f_sqrtJ2_Pa_s": f.fields["f_sqrtJ2_Pa_s"]}, f.symmetry, f.box)
    write_cell_fields(name("fields", f.frame), f.origin, f.h, f.fields,
                      f.fields["fluid_fraction"] > 0)
    if f.with_solids:
        if f.solids is not None:
            points, triangles, index = f.solids
            write_triangles(name("solids", f.frame), points, triangles,
                            cell_data={"solid": index})
        elif os.path.exists(name("solids", f.frame)):
            os.remove(name("solids", f.frame))    # (a resumed run: no solid at this frame now)
    frame_dt, n_frames, t_end = f.frame_time
    write_pvd(os.path.join(f.out, "series.pvd"),
              [(k * frame_dt if k < n_frames else t_end, part, f"frames/{part}_{k:04d}.vtu")
               for k in range(f.frame + 1) for part in f.parts
               if part != "solids" or os.path.exists(name("solids", k))])
    if f.history is not None:
        f.history.add(f.row)
    save_checkpoint(os.path.join(f.out, "checkpoint.npz"), f.state, f.frame)


def beside_by_default() -> bool:
    """Whether a run writes its frames in a second process when not told: where this
    process may run on two cores or more."""
    try:
        return len(os.sched_getaffinity(0)) >= 2
    except AttributeError:                       # (no sched_getaffinity: not Linux)
        return (os.cpu_count() or 1) >= 2


class FrameWriter:
    """Writes one run's frames in the order :meth:`put` gets them; ``beside``: in the
    writer process (else here). One frame at a time is on its way: :meth:`put` waits for
    the one before (so an error stops the frames after it) and raises its error, the same
    exception as written here with its frame named in a note; :meth:`flush` waits until all
    are on disk. ``busy_s``: the seconds spent writing (here, or in the writer process);
    ``written``: the last frame written whole (-1: none yet)."""

    def __init__(self, beside: bool):
        self.beside = bool(beside)
        self.busy_s = 0.0
        self.written = -1
        self._sent = None                # the frame on its way to the process
        self._proc = None
        self._error = None

    def put(self, frame: Frame) -> None:
        self.flush()
        if self.beside:
            try:
                if self._proc is None:
                    self._proc = _worker()
                self._proc.send(frame)
                self._sent = frame
                return
            except _WriterGone as gone:
                self._fall_back(gone)
        self._write_here(frame)
        self._raise()

    def flush(self, raise_errors: bool = True) -> None:
        if self._sent is not None:
            try:
                frame, seconds, err = self._proc.result()
                if frame != self._sent.frame:
                    raise _WriterGone(f"it answered frame {frame} for {self._sent.frame}")
                self._sent = None
                self.busy_s += seconds
                if err is None:
                    self.written = frame
                else:
                    self._note(err, frame, " in the writer process")
            except _WriterGone as gone:
                self._fall_back(gone)
        if raise_errors:
            self._raise()
        else:
            self._error = None

    # -- internals ------------------------------------------------------------------------
    def _write_here(self, frame):
        t0 = time.perf_counter()
        try:
            write(frame)
            self.written = frame.frame
        except Exception as err:         # noqa: BLE001 (kept, raised by _raise)
            self._note(err, frame.frame, "")
        self.busy_s += time.perf_counter() - t0

    def _fall_back(self, gone) -> None:
        """The writer process ended: write here what it had not answered, and go on here."""
        print(f"taichi_vp: the frame writer process stopped ({gone}); this run writes its "
              f"frames itself from here on", file=sys.stderr)
        self.beside = False
        frame, self._sent = self._sent, None
        if frame is not None:
            self._write_here(frame)

    def _note(self, err, frame: int, where: str) -> None:
        if self._error is None:
            if hasattr(err, "add_note"):
                err.add_note(f"(while writing frame {frame}{where})")
            self._error = err

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err


# -- the writer process ---------------------------------------------------------------------
class _WriterGone(Exception):
    pass


_EOF = object()                  # what a reader gets at the end of its stream


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)))
    stream.write(data)
    stream.flush()


def _recv(stream):
    """The next object, or ``_EOF`` at the end of the stream."""
    head = stream.read(8)
    if len(head) < 8:
        return _EOF
    (n,) = struct.unpack("<Q", head)
    data = stream.read(n)
    return pickle.loads(data) if len(data) == n else _EOF


def _reader(stream, into: queue.Queue) -> None:
    """Move what arrives on ``stream`` into ``into`` (so neither side's pipe fills up)."""
    while True:
        try:
            obj = _recv(stream)
        except Exception as err:        # noqa: BLE001 (a broken stream ends the reader)
            print(f"taichi_vp: frame writer stream: {err!r}", file=sys.stderr)
            obj = _EOF
        into.put(obj)
        if obj is _EOF:
            return


class _Process:
    """The writer process, and the thread that reads its answers."""

    def __init__(self):
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        path = [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(path),
               "ENABLE_TAICHI_HEADER_PRINT": "False",
               "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", "from taichi_vp.frames import serve; serve()"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        except OSError as err:
            raise _WriterGone(f"cannot start it: {err}") from None
        self.answers = queue.Queue()
        threading.Thread(target=_reader, args=(self.proc.stdout, self.answers),
                         daemon=True, name="taichi_vp frame answers").start()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, frame: Frame) -> None:
        try:
            _send(self.proc.stdin, frame)
        except (OSError, ValueError) as err:          # (BrokenPipeError; a closed pipe)
            raise _WriterGone(f"cannot send a frame: {err}") from None

    def result(self):
        """(frame, seconds, error or None) of the next frame it wrote."""
        got = self.answers.get()
        if got is _EOF:
            self.answers.put(_EOF)
            raise _WriterGone(f"exit code {self.proc.wait()}")
        return got

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=600)
        except subprocess.TimeoutExpired:
            self.proc.kill()


_PROCESS = None


def _worker() -> _Process:
    """This process's writer process, started (again) if there is none alive."""
    global _PROCESS
    if _PROCESS is None or not _PROCESS.alive():
        _PROCESS = _Process()
    return _PROCESS


@atexit.register
def _stop() -> None:
    """At exit: let the writer finish what it was sent, and wait for it."""
    if _PROCESS is not None:
        _PROCESS.close()


def serve() -> None:
    """The writer process: write the frames that arrive on stdin, in order; answer each
    with (frame, seconds, error or None) on stdout; end at the end of stdin."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C: the run decides, we finish
    if hasattr(os, "nice"):
        try:
            os.nice(5)                               # the run's own work comes first
        except OSError:
            pass
    inp = sys.stdin.buffer
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                                    # a stray print goes to stderr
    frames = queue.Queue()
    threading.Thread(target=_reader, args=(inp, frames), daemon=True).start()
    while True:
        frame = frames.get()
        if frame is _EOF:
            break
        t0 = time.perf_counter()
        err = None
        try:
            write(frame)
        except Exception as e:          # noqa: BLE001 (sent back to the run)
            err = e
            try:
                pickle.dumps(err)
            except Exception:            # noqa: BLE001
                err = RuntimeError("".join(traceback.format_exception_only(type(e), e)))
        _send(out, (frame.frame, time.perf_counter() - t0, err))
    out.close()
