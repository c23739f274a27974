"""One dashboard push: what changed, gathered off viser's event loop thread and applied on it in one go.

Measured on a ch. 4 learner's dashboard (issue 23): a push spent most of its interpreter time in viser's
generic property path (``props_setattr``: a type-hint cast that builds ``NDArray[...]`` aliases at every
assignment, ``np.allclose`` on every pose) and in drawing and encoding pictures that had not changed, all of it
on viser's event loop thread, which then served no websocket. Here:

* :meth:`Outbox.set` runs on the dashboard's own thread: it compares the new value with what the handle holds
  and drops it if equal (send only what changed), casts it once (cached per property), and encodes an image
  right away -- once per push for every handle and every client showing the same array (OpenCV's encoder
  releases the interpreter lock).
* :meth:`Outbox.apply` runs on viser's event loop thread (the only thread that may touch viser, issue 14): it
  stores the values in the handles and queues viser's own update messages, nothing else.
* :class:`ViewGui` is the GUI a learner view gets: views keep viser's plain style (``gui.add_image``,
  ``with folder:``, ``handle.image = ...``, ``handle.remove()``) and run on the dashboard thread; additions and
  other method calls go to viser's thread (rare), assignments to the outbox. So every view, present or future,
  pays only for what changed.

It relies on viser 1.1.1's handle internals (``_impl.props``, ``_queue_update``, ``_user_format``); anything
it does not know is assigned the plain way on viser's thread.
"""

from __future__ import annotations

import contextlib
import time
import typing
from collections.abc import Callable
from typing import Any

import numpy as np

_ARRAY_DTYPES = {np.float16: np.float16, np.float32: np.float32, np.float64: np.float64}
# PNG pictures (plots): zlib level 1 and no row filter. Measured on the ch. 4 pictures (OpenCV 5.1): a 320x240
# image space 0.5 ms instead of 2.9 ms with viser's default (level 3, adaptive filters), 5.3 kB instead of 3.4 kB.
PNG_LEVEL = 1


def encode_image(image: np.ndarray, fmt: str, jpeg_quality: int | None) -> bytes:
    """An RGB(A) picture as JPEG or PNG bytes, as viser's ``_encode_image_binary`` makes them (OpenCV,
    which encodes out of the interpreter lock), with faster PNG settings (``PNG_LEVEL``, no row filter)."""
    import cv2
    from viser._assignable_props_api import colors_to_uint8

    img = colors_to_uint8(np.asarray(image))
    if img.ndim == 2:
        img = img[:, :, None].repeat(3, axis=2)
    bgr = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA if img.shape[-1] == 4 else cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, data = cv2.imencode(".png", bgr, [int(cv2.IMWRITE_PNG_COMPRESSION), PNG_LEVEL,
                                              int(cv2.IMWRITE_PNG_FILTER), int(cv2.IMWRITE_PNG_FILTER_NONE)])
    else:
        ok, data = cv2.imencode(".jpeg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality or 75)])
    if not ok:
        raise RuntimeError(f"could not encode a {img.shape} picture as {fmt}")
    return data.tobytes()


def _caster(props_cls: type, name: str) -> Callable[[Any], Any] | None:
    """How viser casts a value of ``props_cls.name`` (``_cast_value_recursive``), decided once; None if the
    property is not a plain props field."""
    import numpy.typing as npt

    try:
        hint = typing.get_type_hints(props_cls)[name]
    except (KeyError, TypeError, NameError):
        return None
    for dt in _ARRAY_DTYPES:
        if hint == npt.NDArray[dt]:
            return lambda v, dt=dt: np.array(v, dt)  # a copy: the caller may reuse its array
    if hint == npt.NDArray[np.uint8] and "color" in name:
        from viser._assignable_props_api import colors_to_uint8

        return lambda v: np.array(colors_to_uint8(np.asarray(v)))
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            for dt in _ARRAY_DTYPES:
                if args[0] == npt.NDArray[dt]:
                    return lambda v, dt=dt: tuple(np.array(x, dt) for x in v)
    return lambda v: v


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and np.array_equal(a, b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


class Outbox:
    """The changes of one push (see the module docstring); reusable: :meth:`apply` empties it."""

    POSES = ("position", "wxyz")

    def __init__(self) -> None:
        self._ops: dict[Any, tuple] = {}  # ordered; a later set of the same property replaces the earlier one
        self._encoded: dict[tuple[int, str, int | None], tuple[np.ndarray, str, bytes]] = {}
        self._images: dict[int, tuple[Any, np.ndarray]] = {}  # id(handle) -> (handle, a copy of its last array)
        self._casters: dict[tuple[type, str], Callable[[Any], Any] | None] = {}
        self._calls = 0
        self.sets = 0  # values queued (counters, for benchmarks and tests)
        self.unchanged = 0  # values dropped because the handle already held them
        self.encoded = 0  # images encoded
        self.shared = 0  # image assignments that reused an encoding of the same push
        self.encode_s = 0.0  # CPU time spent in the encoders (of the thread that called set)

    def __len__(self) -> int:
        return len(self._ops)

    # -- any thread (the dashboard's) -------------------------------------------------------------------------
    def set(self, handle: Any, name: str, value: Any) -> None:
        """Assign ``handle.name = value`` at the next :meth:`apply`, if it changes anything."""
        key = (id(handle), name)
        impl = getattr(handle, "_impl", None)
        if impl is None:
            self._ops[key] = ("plain", handle, name, value)
            self.sets += 1
            return
        if getattr(impl, "removed", False):  # viser would refuse it; nobody sees it any more
            return
        if name == "image" and hasattr(handle, "_user_format"):
            self._set_image(handle, key, value)
            return
        if name in self.POSES and hasattr(impl, name) and hasattr(impl, "api"):
            v = tuple(float(x) for x in np.asarray(value, float).ravel())
            if len(v) == len(getattr(impl, name)) and tuple(getattr(impl, name).tolist()) == v:
                self._drop(key)
                return
            self._ops[key] = ("pose", handle, name, v)
            self.sets += 1
            return
        if name == "content" and hasattr(handle, "_content") and hasattr(handle, "_image_root"):  # markdown
            if handle._content == value:
                self._drop(key)
                return
            from viser._gui_handles import _parse_markdown

            self._ops[key] = ("markdown", handle, name, (value, _parse_markdown(value, handle._image_root)))
            self.sets += 1
            return
        props = getattr(impl, "props", None)
        cast = self._cast(type(props), name) if props is not None and not isinstance(
            getattr(type(handle), name, None), property) else None
        if cast is None:
            self._ops[key] = ("plain", handle, name, value)
            self.sets += 1
            return
        value = cast(value)
        if _same(getattr(props, name), value):
            self._drop(key)
            return
        self._ops[key] = ("prop", handle, name, value)
        self.sets += 1

    def later(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on viser's thread at the next :meth:`apply`, after the values queued before it."""
        self._calls += 1
        self._ops[("call", self._calls)] = ("call", fn, args)

    def pending(self, handle: Any, name: str) -> tuple[bool, Any]:
        """(True, value) if ``handle.name`` is queued (an image: its array)."""
        op = self._ops.get((id(handle), name))
        if op is None:
            return False, None
        return True, (op[3][0] if op[0] in ("image", "markdown") else op[3])

    def _drop(self, key: tuple) -> None:
        self._ops.pop(key, None)
        self.unchanged += 1

    def _cast(self, cls: type, name: str) -> Callable[[Any], Any] | None:
        k = (cls, name)
        if k not in self._casters:
            self._casters[k] = _caster(cls, name)
        return self._casters[k]

    def _set_image(self, handle: Any, key: tuple, image: Any) -> None:
        arr = np.asarray(image)
        last = self._images.get(id(handle))
        if last is not None and last[0] is handle and _same(last[1], arr):  # unchanged: not encoded, not sent
            self._drop(key)
            return
        fmt = handle._user_format
        if fmt == "auto":
            fmt = "png" if arr.ndim == 3 and arr.shape[2] == 4 else "jpeg"
        quality = handle._jpeg_quality if fmt == "jpeg" else None
        ek = (id(arr), fmt, quality)
        hit = self._encoded.get(ek)
        if hit is not None and hit[0] is arr:
            self.shared += 1
        else:
            t0 = time.thread_time()
            hit = self._encoded[ek] = (arr, fmt, encode_image(arr, fmt, quality))
            self.encode_s += time.thread_time() - t0
            self.encoded += 1
        kept = arr.copy()  # the caller may draw into its array again
        self._images[id(handle)] = (handle, kept)
        self._ops[key] = ("image", handle, "image", (kept, hit[1], hit[2]))
        self.sets += 1

    # -- viser's event loop thread ----------------------------------------------------------------------------
    def apply(self) -> int:
        """Store every queued value in its handle and queue viser's messages; returns how many were applied."""
        ops, self._ops = self._ops, {}
        self._encoded = {}  # the arrays of this push may be freed: an id may come back for another array
        n = 0
        for op in ops.values():
            kind = op[0]
            if kind == "call":
                op[1](*op[2])
                continue
            _, handle, name, value = op
            impl = getattr(handle, "_impl", None)
            if impl is not None and getattr(impl, "removed", False):
                self._images.pop(id(handle), None)
                continue
            n += 1
            if kind == "prop":
                setattr(impl.props, name, value)
                handle._queue_update(name, value)
            elif kind == "pose":
                self._pose(handle, name, value)
            elif kind == "image":
                arr, fmt, data = value
                object.__setattr__(handle, "_image", arr)
                props = impl.props
                if props._format != fmt:
                    props._format = fmt
                    handle._queue_update("_format", fmt)
                if props._data != data:
                    props._data = data
                    handle._queue_update("_data", data)
            elif kind == "markdown":
                text, parsed = value
                object.__setattr__(handle, "_content", text)
                if impl.props._markdown != parsed:
                    impl.props._markdown = parsed
                    handle._queue_update("_markdown", parsed)
            else:
                setattr(handle, name, value)
        for k in [k for k, (h, _) in self._images.items() if getattr(h._impl, "removed", False)]:
            del self._images[k]
        return n

    @staticmethod
    def _pose(handle: Any, name: str, value: tuple) -> None:
        from viser import _messages

        impl = handle._impl
        getattr(impl, name)[:] = value
        cls = _messages.SetPositionMessage if name == "position" else _messages.SetOrientationMessage
        impl.api._queue_scene_message(cls(impl.name, value))


class ViewContext:
    """What the proxies of one view share: the outbox of the current push, the way to viser's thread, the
    container new elements go into, and the containers of the ``with`` blocks open on the dashboard thread."""

    def __init__(self, run_on_loop: Callable[[Callable[[], Any]], Any], outbox: Outbox, base: Any = None):
        self.run_on_loop = run_on_loop
        self.outbox = outbox
        self.base = base
        self.stack: list[Any] = []

    def call(self, target: Any, name: str, args: tuple, kwargs: dict) -> Any:
        containers = ([self.base] if self.base is not None else []) + list(self.stack)

        def run() -> Any:
            with contextlib.ExitStack() as es:
                for c in containers:
                    es.enter_context(c)
                return getattr(target, name)(*args, **kwargs)

        return self.wrap(self.run_on_loop(run))

    def wrap(self, value: Any) -> Any:
        return Proxy(value, self) if hasattr(value, "_impl") else value


class Proxy:
    """A viser handle as a view sees it (see :class:`ViewGui`)."""

    __slots__ = ("_real", "_ctx")

    def __init__(self, real: Any, ctx: ViewContext):
        object.__setattr__(self, "_real", real)
        object.__setattr__(self, "_ctx", ctx)

    def __setattr__(self, name: str, value: Any) -> None:
        self._ctx.outbox.set(self._real, name, value)

    def __getattr__(self, name: str) -> Any:
        queued, value = self._ctx.outbox.pending(self._real, name)
        if queued:
            return value
        value = getattr(self._real, name)
        if callable(value) and not isinstance(value, np.ndarray) and hasattr(value, "__self__"):
            return lambda *a, **k: self._ctx.call(self._real, name, a, k)
        return value

    def __enter__(self) -> Proxy:
        self._ctx.stack.append(self._real)
        return self

    def __exit__(self, *exc: Any) -> None:
        self._ctx.stack.pop()

    def __repr__(self) -> str:
        return f"Proxy({self._real!r})"


class ViewGui(Proxy):
    """The GUI API a learner view is built with: its ``add_*`` calls run on viser's thread (inside the view's
    container), the handles they return are proxies whose assignments go to the push's :class:`Outbox`."""

    def __init__(self, gui: Any, ctx: ViewContext):
        super().__init__(gui, ctx)
