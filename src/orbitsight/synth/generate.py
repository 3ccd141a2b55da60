"""``orbitsight generate``: synthetic stereo recordings with exact ground truth.

A recording is built in a hidden ``.NAME.partial`` folder beside its final
place and renamed only when every frame, the telemetry and the COCO file are
written, so an interrupted run never leaves a recording that looks complete.
Rerunning the same command resumes: frames whose ground truth exists are kept
(each frame depends only on the seed and its index, so the result is the same).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import pickle
import shutil
import sys
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from orbitsight import __version__
from orbitsight.errors import OrbitsightError
from orbitsight.io.recording import frame_name, write_json_atomic, write_png_atomic
from orbitsight.io.rig import Rig, default_rig
from orbitsight.synth.groundtruth import (
    GT_DEPTH_SCALE,
    build_coco,
    depth_to_u16,
    read_frame_records,
    write_frame_gt,
)

#: Ranges of the optional lens distortion (OpenCV k1, k2, p1, p2): a mild
#: barrel-to-pincushion spread typical of 4–8 mm machine-vision lenses.
DISTORTION_RANGES = ((-0.15, 0.05), (-0.03, 0.08), (-0.001, 0.001), (-0.001, 0.001))


@dataclass(frozen=True)
class GenerateOptions:
    """What ``orbitsight generate`` makes; the CLI flags map one to one."""

    frames: int = 30
    """Frames per recording."""
    seed: int = 0
    """Master seed: the same seed gives the same recording, byte for byte."""
    depth: bool = False
    """Also write ``depth/`` (16-bit, rig depth_scale), as an RGB-D sensor would."""
    scenes: int = 1
    """Recordings to make; above 1, OUT holds ``scene_NNNNN/`` folders."""
    shard: tuple[int, int] = (0, 1)
    """(i, n): make only the scenes s with s % n == i (disjoint across machines)."""
    workers: int = 1
    """Processes rendering frames in parallel."""
    baseline: float = 0.12
    """Stereo baseline in metres."""
    image_size: tuple[int, int] = (640, 480)
    """(width, height) in pixels."""
    distortion: bool = False
    """Give both cameras random mild lens distortion (written into rig.json)."""
    moving: int = 0
    """Number of objects that move during the recording."""
    overwrite: bool = False
    """Replace an existing recording at OUT."""
    progress: bool = True
    """Show a progress bar on stderr."""
    scene_overrides: dict = field(default_factory=dict)
    """Extra SceneConfig fields (tests and benchmarks)."""

    def __post_init__(self):
        if self.frames < 1:
            raise OrbitsightError(f"--frames must be at least 1, got {self.frames}")
        if self.scenes < 1:
            raise OrbitsightError(f"--scenes must be at least 1, got {self.scenes}")
        if self.workers < 1:
            raise OrbitsightError(f"--workers must be at least 1, got {self.workers}")
        i, n = self.shard
        if n < 1 or not 0 <= i < n:
            raise OrbitsightError(f"--shard {i}/{n}: need 0 <= i < n")
        if n > self.scenes:
            raise OrbitsightError(
                f"--shard {i}/{n}: shards split scenes, so --scenes must be at least {n}"
            )
        if self.seed < 0:
            raise OrbitsightError(f"--seed must be non-negative, got {self.seed}")
        if self.moving < 0:
            raise OrbitsightError(f"--moving must be non-negative, got {self.moving}")


def scene_seed(seed: int, scene: int, scenes: int) -> int:
    """Seed of one scene: the master seed itself for a single recording."""
    if scenes == 1:
        return seed
    return int(np.random.SeedSequence([seed, scene]).generate_state(1)[0])


def make_rig(opts: GenerateOptions, seed: int) -> Rig:
    rig = default_rig(opts.baseline, opts.image_size)
    if not opts.distortion:
        return rig
    rng = np.random.default_rng([seed, 7])
    dists = [np.array([rng.uniform(*r) for r in DISTORTION_RANGES] + [0.0]) for _ in range(2)]
    return Rig(rig.image_size, rig.K_left, dists[0], rig.K_right, dists[1], rig.T_right_left,
               rig.depth_scale)


def _scene_config(opts: GenerateOptions):
    from orbitsight.synth.scene import SceneConfig

    fields = dict(opts.scene_overrides)
    fields.setdefault("n_moving", opts.moving)
    try:
        return SceneConfig(**fields)
    except TypeError as e:
        raise OrbitsightError(f"bad scene configuration: {e}") from None


# This process's rendering state: the recording's scene, rig, folder and depth flag,
# and in a parallel run the shared counters and the recording's epoch.
_W: dict = {}


def _init_worker(scene, rig: Rig, root: str, depth: bool) -> None:
    """The rendering state of a recording rendered by this process alone."""
    _W.update(scene=scene, rig=rig, root=Path(root), depth=depth)


@contextlib.contextmanager
def _worker_env():
    """Environment for helper processes: no nested BLAS or OpenMP threads (one core each)."""
    env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _draw(n: int, render_item, after_item=None) -> int:
    """Call ``render_item(i)`` for every i < n this process draws from the shared counter.

    Draws until the items are used up, so fast and slow processes share the work out
    by themselves; returns how many items this process rendered.  A helper whose
    recording is over (the shared epoch moved on) draws nothing.
    """
    nxt, done, epoch, _ = _W["shared"]
    mine = _W["epoch"]
    k = 0
    while True:
        with _locked(nxt):
            if epoch.value != mine:
                return k
            i = nxt.value
            nxt.value = i + 1
        if i >= n:
            return k
        render_item(i)
        with _locked(done):
            done.value += 1
        k += 1
        if after_item is not None:
            after_item()


@contextlib.contextmanager
def _locked(value):
    """Hold the lock of a shared counter; fail, rather than wait for ever, when a
    process that died holding it never gives it back."""
    lock = value.get_lock()
    if not lock.acquire(timeout=HELPER_STALL_S):
        raise OrbitsightError(f"a shared frame counter stayed locked for {HELPER_STALL_S:.0f} s "
                              "(a helper process died holding it?)")
    try:
        yield
    finally:
        lock.release()


def _render_shared(todo: list[int], on_frame=None) -> int:
    """Render the frames ``todo`` of the current recording, shared with the others."""
    return _draw(len(todo), lambda i: _render_one(todo[i]), on_frame)


def _helper_context():
    """The multiprocessing context of the helper processes: a forkserver that has
    imported the renderer (its compiled kernels included), else spawn."""
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(["orbitsight.synth._helper_boot", "orbitsight.synth.generate",
                                    "orbitsight.synth.render"])
    return ctx


HELPER_START_WAIT_S = 300.0
"""How long closing the helpers waits for a start still under way (a cold kernel
cache makes the forkserver compile the kernels first)."""

HELPER_STOP_WAIT_S = 10.0
"""How long a helper asked to stop may take to finish its frame before it is killed."""


class _Helpers:
    """``n`` helper processes that render frames beside this one, kept for a whole
    ``generate()`` call so later recordings (``--scenes``) find them running.

    They are started from a thread, because a new helper takes a moment (the
    forkserver's import of the renderer, when it is not yet running), while this
    process renders from the first moment.  All processes draw frames from one
    shared counter, so fast and slow ones share the work out by themselves.  Each
    casts rays with cores // workers threads: 2 x 2 threads on two cores measured
    slower than 2 x 1.

    Plain processes, each with a pipe, rather than a ``multiprocessing.Pool``: every
    wait on them is bounded, a helper that dies is seen at once, and closing them
    cannot hang on a lock that a killed helper held.
    """

    def __init__(self, workers: int):
        ctx = _helper_context()
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        self.n = workers - 1
        self.ray_threads = max(1, (cores or 1) // workers)
        # next item, items done, the recording's epoch, helpers started
        self.shared = tuple(ctx.Value("q", 0) for _ in range(4))
        self.noted = False
        self._lock = threading.Lock()
        self._procs: list = []  # (process, this process's end of its pipe), once started
        self._task = None  # the current recording's task, for helpers that start late
        self._closing = False
        self._error: BaseException | None = None
        self._env = None
        unimportable = _unimportable_main()
        if unimportable is not None:
            self._note(f"helper processes cannot import this program ({unimportable})")
            self.n = 0
            self._starter = None
            return

        def start():
            try:
                for _ in range(self.n):
                    here, there = ctx.Pipe()
                    proc = ctx.Process(target=_helper_main, name="orbitsight-helper",
                                       args=(there, self.ray_threads, self.shared), daemon=True)
                    proc.start()
                    there.close()
                    with self._lock:
                        if self._closing:
                            _stop([(proc, here)])
                            return
                        self._procs.append((proc, here))
                        if self._task is not None:
                            _send(here, self._task)
            except BaseException as e:  # reported by note_failed()
                self._error = e

        # The environment holds until close(): the start thread (and a forkserver it
        # starts, with every later helper) reads it whenever it gets there.
        self._env = _worker_env()
        self._env.__enter__()
        self._starter = threading.Thread(target=start, daemon=True)
        self._starter.start()

    def next_recording(self, rig: Rig, root: Path, depth: bool, todo: list[int]) -> int:
        """Start a new recording: reset the counters and hand its task to every helper
        (and to those that start later); returns its epoch (stale tasks skip it)."""
        nxt, done, epoch, _ = self.shared
        with _locked(nxt):
            epoch.value += 1
            nxt.value, done.value = 0, 0
            e = epoch.value
        with self._lock:
            self._task = (rig, str(root), depth, todo, e)
            for _, conn in self._procs:
                _send(conn, self._task)
        return e

    def end_recording(self) -> None:
        """Stop helpers drawing frames of the current recording (after an error)."""
        nxt, _, epoch, _ = self.shared
        with _locked(nxt):
            epoch.value += 1
        with self._lock:
            self._task = None

    def check(self, epoch: int) -> None:
        """Raise the error a helper met in recording ``epoch`` (older ones are stale)."""
        with self._lock:
            procs = list(self._procs)
        for _, conn in procs:
            while True:
                try:
                    if not conn.poll():
                        break
                    kind, e, exc, tb = conn.recv()
                except (EOFError, OSError):
                    break  # the helper has gone; alive() tells
                if kind == "error" and e == epoch:
                    exc.add_note(f"in a helper process:\n{tb}")
                    raise exc

    def alive(self) -> list[int | None]:
        """Exit codes of the started helpers (None while one runs)."""
        with self._lock:
            return [p.exitcode for p, _ in self._procs]

    def note_failed(self) -> None:
        """Say once when no helper could start (so this process rendered alone)."""
        if self._error is not None:
            self._note(f"they could not be started: {self._error}")
            return
        codes = self.alive()
        if codes and all(c is not None for c in codes) and self.shared[3].value == 0:
            self._note(f"they exited as they started, exit codes {codes}")

    def _note(self, why: str) -> None:
        if not self.noted:
            self.noted = True
            print(f"orbitsight generate: rendering in this process alone: {why}",
                  file=sys.stderr)

    def close(self) -> None:
        """Stop the helpers: each finishes its frame; one that does not is killed."""
        with self._lock:
            self._closing = True
            procs, self._procs = self._procs, []
        _stop(procs)
        if self._starter is not None:
            self._starter.join(HELPER_START_WAIT_S)
        with self._lock:  # a helper that started meanwhile stopped itself in start()
            late, self._procs = self._procs, []
        _stop(late)
        if self._env is not None:
            self._env.__exit__(None, None, None)
            self._env = None


def _unimportable_main() -> str | None:
    """Why helper processes could not import this program's main module, or None.

    The forkserver's (and spawn's) children run the main module again by its path,
    unless it was run as a module (``-m``); a program read from stdin (path
    ``<stdin>``) has no file to run, and each child would fail as it starts.
    """
    main = sys.modules.get("__main__")
    if getattr(getattr(main, "__spec__", None), "name", None) is not None:
        return None
    path = getattr(main, "__file__", None)
    if path is None or os.path.exists(path):
        return None  # an interactive session (children skip the main module), or a file
    return f"its main module {path!r} is not a file; a program read from stdin?"


def _send(conn, msg) -> None:
    try:
        conn.send(msg)
    except OSError:
        pass  # the helper has gone: alive() says so


def _stop(procs) -> None:
    """Ask helper processes to stop, then wait; kill those still running after
    HELPER_STOP_WAIT_S."""
    for _, conn in procs:
        _send(conn, None)
    deadline = time.monotonic() + HELPER_STOP_WAIT_S
    for proc, _ in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
    for proc, conn in procs:
        if proc.exitcode is None:
            proc.kill()
            proc.join(5.0)
        conn.close()


def _helper_main(conn, ray_threads: int, shared) -> None:
    """A helper process: render the frames it draws of each recording it is handed,
    until it is told to stop (None) or this process's end of the pipe closes."""
    import signal

    from orbitsight.synth import render

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    render.NTHREADS = ray_threads
    _W["shared"] = shared
    started = shared[3]
    with _locked(started):
        started.value += 1
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        try:
            _helper_task(*task)
        except BaseException as exc:
            try:
                pickle.dumps(exc)
            except Exception:
                exc = RuntimeError(repr(exc))
            _send(conn, ("error", task[-1], exc, traceback.format_exc()))


SCENE_FILE = ".scene.pickle"
"""The scene of a recording being made, for its helpers, in its ``.partial`` folder.

Helpers load it rather than receive it through the pipe: a recording's task stays
a few kilobytes however big its scene is."""


def _helper_task(rig: Rig, root: str, depth: bool, todo: list[int], epoch: int) -> int:
    """One recording's share of frames in a helper process (none once it is over)."""
    if _W["shared"][2].value != epoch:
        return 0  # a late task: its recording is finished (its folder may be gone)
    if _W.get("epoch") != epoch:
        try:
            with open(Path(root) / SCENE_FILE, "rb") as fh:
                scene = pickle.load(fh)
        except FileNotFoundError:
            if _W["shared"][2].value != epoch:
                return 0  # the recording finished while this helper was getting to it
            raise
        _W.update(scene=scene, rig=rig, root=Path(root), depth=depth, epoch=epoch)
    return _render_shared(todo)


HELPER_STALL_S = 120.0
"""A recording fails when frames that helpers drew stay unfinished this long."""


def _render_parallel(scene, rig: Rig, root: Path, opts: GenerateOptions, todo: list[int],
                     bar, helpers: _Helpers | None = None) -> None:
    """Render ``todo`` in this process and the helper processes of ``helpers``
    (``opts.workers - 1`` new ones, closed at the end, when None)."""
    from orbitsight.synth import render

    own = helpers is None
    if own:
        helpers = _Helpers(opts.workers)
    nxt, done, _, started = helpers.shared
    shown = [0]
    tmp = root / (SCENE_FILE + ".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(scene, fh, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(root / SCENE_FILE)
    epoch = helpers.next_recording(rig, root, opts.depth, todo)

    def progress():
        n = done.value
        bar.update(n - shown[0])
        shown[0] = n
        helpers.check(epoch)

    saved = render.NTHREADS, dict(_W)
    try:
        _W.update(scene=scene, rig=rig, root=Path(root), depth=opts.depth,
                  shared=helpers.shared, epoch=epoch)
        render.NTHREADS = helpers.ray_threads
        _render_shared(todo, progress)
        # Wait for the frames the helpers drew, not for their tasks: a helper that
        # has not started drew none (its task, when it comes, finds the epoch moved on).
        last, since = done.value, time.monotonic()
        while done.value < len(todo):
            progress()
            time.sleep(0.02)
            if done.value != last:
                last, since = done.value, time.monotonic()
                continue
            codes = helpers.alive()
            if codes and all(c is not None for c in codes):
                time.sleep(0.1)  # a last frame's count may still be on its way
                if done.value == last:
                    raise OrbitsightError(
                        f"{root}: {len(todo) - done.value} frames drawn by helper processes "
                        f"were not finished: the helpers exited (codes {codes})")
            elif time.monotonic() - since > HELPER_STALL_S:
                raise OrbitsightError(
                    f"{root}: {len(todo) - done.value} frames drawn by helper processes "
                    f"were not finished within {HELPER_STALL_S:.0f} s (a helper is stuck?)")
        progress()
        if started.value == 0:
            helpers.note_failed()
    except BaseException:
        helpers.end_recording()
        own = True  # helpers may still be drawing frames of this recording: stop them
        raise
    finally:
        render.NTHREADS = saved[0]
        _W.clear()
        _W.update(saved[1])
        if own:
            helpers.close()


def _render_one(frame: int) -> int:
    from orbitsight.synth.render import render_frame

    scene, rig, root = _W["scene"], _W["rig"], _W["root"]
    fr = render_frame(scene, rig, frame)
    name = frame_name(frame)
    write_png_atomic(root / "left" / name, fr.left_rgb)
    write_png_atomic(root / "right" / name, fr.right_rgb)
    if _W["depth"]:
        write_png_atomic(root / "depth" / name, depth_to_u16(fr.depth_left, rig.depth_scale))
    write_frame_gt(root, fr, frame, frame / scene.fps)
    return frame


def _manifest(opts: GenerateOptions, seed: int) -> dict:
    keep = asdict(opts)
    for k in ("scenes", "shard", "workers", "overwrite", "progress", "seed"):
        keep.pop(k)
    return {"generator": "orbitsight", "version": __version__, "seed": seed, "options": keep}


@dataclass
class _Recording:
    """One recording being made: where, from which seed, and the frames still to render."""

    out: Path
    seed: int
    partial: Path
    """The hidden ``.NAME.partial`` folder it is built in."""
    rig: Rig
    todo: list[int]
    manifest: dict


def _prepare(out: Path, seed: int, opts: GenerateOptions) -> _Recording:
    """Set up (or resume) the ``.partial`` folder of the recording at ``out``."""
    out = Path(out)
    if out.exists() and not opts.overwrite:
        raise OrbitsightError(f"{out}: already exists (pass --overwrite to replace it)")
    partial = out.parent / f".{out.name}.partial"
    manifest = _manifest(opts, seed)
    mpath = partial / "generation.json"
    if partial.exists():
        try:
            same = json.loads(mpath.read_text()) == json.loads(json.dumps(manifest))
        except (OSError, json.JSONDecodeError):
            same = False
        if not same:
            shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    write_json_atomic(mpath, manifest, indent=2)
    todo = [f for f in range(opts.frames) if not _frame_done(partial, f)]
    return _Recording(out, seed, partial, make_rig(opts, seed), todo, manifest)


def _frame_done(partial: Path, frame: int) -> bool:
    """A frame is done once its ground-truth JSON exists (it is written last)."""
    return (partial / "gt" / "frames" / frame_name(frame).replace(".png", ".json")).exists()


def _sample(rec: _Recording, opts: GenerateOptions):
    from orbitsight.synth.scene import sample_scene

    return sample_scene(rec.seed, _scene_config(opts), opts.frames, rec.rig)


def _finish(rec: _Recording, scene, opts: GenerateOptions) -> Path:
    """Telemetry, the COCO file and scene.json of a recording whose frames are all
    written; then the ``.partial`` folder takes the recording's place."""
    from orbitsight.synth.groundtruth import scene_description

    partial, out = rec.partial, rec.out
    records = read_frame_records(partial)
    with open(partial / "telemetry.jsonl.tmp", "w") as fh:
        for r in records:
            fh.write(json.dumps({"frame": r["frame"], "time": r["time"],
                                 "T_world_cam": r["T_world_cam"]}) + "\n")
    (partial / "telemetry.jsonl.tmp").replace(partial / "telemetry.jsonl")
    write_json_atomic(partial / "gt" / "coco.json", build_coco(records, rec.rig.image_size))
    desc = scene_description(scene, partial / "gt")
    desc.update(seed=rec.seed, frames=opts.frames, gt_depth_scale=GT_DEPTH_SCALE,
                generator=rec.manifest)
    write_json_atomic(partial / "gt" / "scene.json", desc, indent=2)
    rec.rig.save(partial / "rig.json")
    (partial / SCENE_FILE).unlink(missing_ok=True)
    (partial / "generation.json").unlink()

    if out.exists():
        trash = out.parent / f".{out.name}.old"
        shutil.rmtree(trash, ignore_errors=True)
        out.rename(trash)
        partial.rename(out)
        shutil.rmtree(trash)
    else:
        partial.rename(out)
    return out


def generate_recording(out: Path, seed: int, opts: GenerateOptions,
                       helpers: _Helpers | None = None) -> Path:
    """Make one recording at ``out``; resumes a matching ``.partial`` folder.

    ``helpers``: helper processes to share the frames with; None starts
    ``opts.workers - 1`` for this recording.
    """
    rec = _prepare(out, seed, opts)
    scene = _sample(rec, opts)
    bar = tqdm(total=opts.frames, initial=opts.frames - len(rec.todo), unit="frame",
               desc=rec.out.name, disable=not opts.progress, file=sys.stderr)
    try:
        if opts.workers == 1 or len(rec.todo) <= 1:
            _init_worker(scene, rec.rig, str(rec.partial), opts.depth)
            for f in rec.todo:
                _render_one(f)
                bar.update()
        else:
            _render_parallel(scene, rec.rig, rec.partial, opts, rec.todo, bar, helpers)
    finally:
        bar.close()
    return _finish(rec, scene, opts)


def generate(out: str | Path, opts: GenerateOptions) -> list[Path]:
    """Make the recordings ``opts`` asks for under ``out``; returns their folders."""
    out = Path(out)
    if opts.workers == 1:
        return _generate(out, opts, None)
    helpers = _Helpers(opts.workers)
    try:
        return _generate(out, opts, helpers)
    finally:
        helpers.close()


def _generate(out: Path, opts: GenerateOptions, helpers: _Helpers | None) -> list[Path]:
    if opts.scenes == 1:
        return [generate_recording(out, opts.seed, opts, helpers)]
    out.mkdir(parents=True, exist_ok=True)
    i, n = opts.shard
    made = []
    for s in range(i, opts.scenes, n):
        path = out / f"scene_{s:05d}"
        if path.exists() and not opts.overwrite:
            made.append(path)  # finished by an earlier run: resuming a dataset skips it
            continue
        made.append(generate_recording(path, scene_seed(opts.seed, s, opts.scenes), opts,
                                       helpers))
    return made
