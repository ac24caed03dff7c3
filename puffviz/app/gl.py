"""The app's one drawing thread: every VTK object of every session is made, drawn and freed there.

VTK and its off-screen OpenGL context are not safe to use from several threads at once: a GL context belongs to the
thread that made it, and VTK keeps process-wide state that its objects share without locks (the font cache that
draws every text, the shader and texture caches of the window class). Sessions that each drew from their own thread
made, drew and freed views at the same moment on several threads. So the process has one :class:`RenderService`
thread; each session owns a :class:`Canvas` on it, through which its worker asks for pictures. A canvas keeps the
latest request only (a newer one replaces one not yet started), and the service serves the canvases with work in
turn, so a busy session cannot starve another. Encoding the picture (JPEG) happens on a second thread, so that the
drawing thread can start the next picture meanwhile.

:func:`shutdown` (registered with ``atexit``, and called by the server when it stops) closes every view on the
drawing thread and ends both threads before the interpreter tears down the modules they use.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import io
import threading
import time
from concurrent.futures import ThreadPoolExecutor

_LOCK = threading.Lock()
_SERVICE = None


class DrawTurn:
    """Turns between the drawing thread's Python work and engines that hold the GIL while they advance.

    An engine call that holds the GIL for a whole slice, entered while the drawing thread is between two steps of a
    picture, keeps that thread waiting for the GIL until the slice ends, at every one of the many points where a
    picture's Python work lets the GIL go (numpy, VTK): a picture of 20 ms took 100 ms. So such engines advance
    inside :meth:`slice`, and the drawing thread does its Python work inside :meth:`drawing`: each waits for the
    other, instead of for the GIL, and the engines run while the drawing thread renders (VTK's ``Render``, which
    releases the GIL) or idles.
    """

    def __init__(self):
        self._cv = threading.Condition()
        self._engine = threading.Lock()     # one GIL-holding slice at a time (they could not run together anyway)
        self._drawing = 0
        self._slices = 0
        self._rendering_since = None    # perf_counter() when the drawing thread entered Render, or None
        self.render_s = 0.015           # a running estimate of one Render's wall time
        self.waited = 0.0               # wall s the drawing thread has waited for its turn

    def window(self, longest: float) -> float:
        """Wall seconds an engine slice may take before the drawing thread wants its turn: the rest of the render
        in progress (it needs the turn again to read the picture back), else ``longest``."""
        with self._cv:
            since = self._rendering_since
        if since is None:
            return longest
        return min(longest, max(0.002, self.render_s - (time.perf_counter() - since)))

    @contextlib.contextmanager
    def rendering(self):
        """Around a GIL-free render on the drawing thread: engines may advance meanwhile."""
        t0 = time.perf_counter()
        with self._cv:
            self._rendering_since = t0
        try:
            yield
        finally:
            wall = time.perf_counter() - t0
            with self._cv:
                self._rendering_since = None
            self.render_s = 0.8 * self.render_s + 0.2 * wall

    @contextlib.contextmanager
    def slice(self, gap: float = 0.0):
        """Around one engine call that holds the GIL. Such calls run one at a time, and each is followed by ``gap``
        seconds in which no engine holds the GIL: the page's event loop (sessions, messages) gets its turn even when
        several sessions play at once."""
        with self._engine:
            with self._cv:
                while self._drawing:
                    self._cv.wait()
                self._slices += 1
            try:
                yield
            finally:
                with self._cv:
                    self._slices -= 1
                    self._cv.notify_all()
                if gap > 0:
                    time.sleep(gap)

    @contextlib.contextmanager
    def drawing(self):
        t0 = time.perf_counter()
        with self._cv:
            self._drawing += 1
            while self._slices:
                self._cv.wait()
        self.waited += time.perf_counter() - t0
        try:
            yield
        finally:
            with self._cv:
                self._drawing -= 1
                self._cv.notify_all()


class DrawJob:
    """What a worker asks a canvas for: a picture of ``snapshots`` with ``view_config``.

    ``key`` names the view the picture needs (scene, compare, labels, size); a canvas whose view has another key
    builds a new one with ``make_view()`` (on the drawing thread). ``finish(jpeg | None, error, timing)``
    is called on the encoding thread with the result.
    """

    def __init__(self, key, make_view, apply_config, snapshots, finish, reset_camera=False, quality=80):
        self.key = key
        self.make_view = make_view
        self.apply_config = apply_config
        self.snapshots = snapshots
        self.finish = finish
        self.reset_camera = reset_camera
        self.quality = quality
        self.submitted = time.perf_counter()


class Canvas:
    """A session's place on the drawing thread: its view (made, used and closed only there) and its latest job."""

    def __init__(self, service: "RenderService"):
        self._service = service
        self._lock = threading.Lock()
        self._job = None
        self._drawing = False
        self._closing = False
        self.free = threading.Event()       # set while no job waits or is drawn
        self.free.set()
        self.closed = threading.Event()
        self.view = None            # the PuffView (touch it on the drawing thread only; reading settings is fine)
        self._key = None
        self.draw_s = 0.0           # wall s of the last update + render + read-back

    @property
    def turn(self) -> DrawTurn:
        return self._service.turn

    @property
    def busy(self) -> bool:
        """A job is waiting or being drawn (the worker then keeps simulating instead of asking for another)."""
        with self._lock:
            return self._job is not None or self._drawing

    def draw(self, job: DrawJob) -> None:
        with self._lock:
            if self._closing:
                return
            self._job = job
            self.free.clear()
        self._service._schedule(self)

    def close(self) -> None:
        """Free the view (on the drawing thread, soon); no picture is drawn after this."""
        with self._lock:
            self._closing = True
            self._job = None
        self._service._schedule(self)

    # ---------------------------------------------------------------- on the drawing thread
    def _work(self) -> None:
        with self._lock:
            job, self._job = self._job, None
            closing = self._closing
            self._drawing = job is not None and not closing
        if closing:
            self._close_view()
            self.free.set()
            return
        if job is None:
            with self._lock:
                if self._job is None:
                    self.free.set()
            return
        try:
            rgb, error = None, None
            t0 = time.perf_counter()
            waited0 = self._service.turn.waited
            try:
                turn = self._service.turn
                if self.view is None or self._key != job.key:
                    with turn.drawing():
                        self._close_view(final=False)
                        self.view = job.make_view()
                        self._key = job.key
                with turn.drawing():
                    if job.reset_camera:
                        self.view.reset_camera()
                    job.apply_config(self.view)
                    self.view.update(job.snapshots)
                with turn.rendering():
                    self.view.render()      # releases the GIL: engines advance meanwhile
                with turn.drawing():
                    rgb = self.view.read()
            except Exception as err:  # noqa: BLE001 - a failed picture goes to the page as a message
                error = err
            self.draw_s = time.perf_counter() - t0
            self._service._encode(job, rgb, error, self.draw_s, self._service.turn.waited - waited0)
        finally:
            with self._lock:
                self._drawing = False
                if self._job is None:
                    self.free.set()

    def _close_view(self, final: bool = True) -> None:
        if self.view is not None:
            try:
                self.view.close()
            finally:
                self.view = None
                self._key = None
        if final:
            self.closed.set()
            self._service._forget(self)


class RenderService:
    """The drawing thread and the encoding thread of the process (see the module docstring)."""

    def __init__(self):
        self._cv = threading.Condition()
        self._ready = collections.OrderedDict()     # canvases with work, oldest first
        self._canvases = set()
        self._stopping = False
        self.turn = DrawTurn()
        self._encoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="puffviz-encode")
        self.thread = threading.Thread(target=self._loop, name="puffviz-render", daemon=True)
        self.thread.start()

    def canvas(self) -> Canvas:
        c = Canvas(self)
        with self._cv:
            if self._stopping:
                raise RuntimeError("the app is shutting down")
            self._canvases.add(c)
        return c

    @property
    def canvases(self) -> int:
        with self._cv:
            return len(self._canvases)

    def _schedule(self, canvas: Canvas) -> None:
        with self._cv:
            self._ready[canvas] = None
            self._ready.move_to_end(canvas)
            self._cv.notify()

    def _forget(self, canvas: Canvas) -> None:
        with self._cv:
            self._canvases.discard(canvas)

    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._ready and not self._stopping:
                    self._cv.wait()
                if self._stopping and not self._ready:
                    break
                canvas, _ = self._ready.popitem(last=False)
            canvas._work()
        with self._cv:
            left = list(self._canvases)
        for c in left:
            with c._lock:
                c._closing = True
                c._job = None
            c._close_view()

    def _encode(self, job: DrawJob, rgb, error, draw_s: float, waited_s: float) -> None:
        def run():
            jpeg = None
            err = error
            t0 = time.perf_counter()
            if rgb is not None:
                try:
                    from PIL import Image
                    buf = io.BytesIO()
                    Image.fromarray(rgb).save(buf, "JPEG", quality=int(job.quality))
                    jpeg = buf.getvalue()
                except Exception as e:  # noqa: BLE001
                    err = e
            job.finish(jpeg, err, dict(draw_s=draw_s, turn_wait_s=waited_s, encode_s=time.perf_counter() - t0,
                                       queued_s=t0 - job.submitted))
        try:
            self._encoder.submit(run)
        except RuntimeError:        # shutting down: nobody waits for this picture
            pass

    def stop(self, timeout: float = 10.0) -> None:
        """Close every view on the drawing thread, then end both threads."""
        with self._cv:
            self._stopping = True
            self._cv.notify()
        if threading.current_thread() is not self.thread:
            self.thread.join(timeout)
        self._encoder.shutdown(wait=True, cancel_futures=True)


def service() -> RenderService:
    """The process's drawing service (started on first use)."""
    global _SERVICE
    with _LOCK:
        if _SERVICE is None:
            _SERVICE = RenderService()
        return _SERVICE


def running() -> RenderService | None:
    with _LOCK:
        return _SERVICE


def shutdown(timeout: float = 10.0) -> None:
    """Stop the drawing service (every view closed on its own thread). Safe to call more than once."""
    global _SERVICE
    with _LOCK:
        svc, _SERVICE = _SERVICE, None
    if svc is not None:
        svc.stop(timeout)


atexit.register(shutdown)
