"""Who may drive the lab, and what a client may send it (Jupyter's model: a token, an Origin and a Host check).

viser 1.1.1 serves its page and its websocket on one port and accepts an upgrade from any Origin. Its stock
client builds the websocket URL from the page's address *without* the query string (``App.tsx``:
``getDefaultServerFromUrl``), so a ``?token=`` in the page URL never reaches the upgrade by itself. What we do:

* ``GET /?token=T`` (the URL ``lab serve`` prints) answers the page and sets a cookie ``lab-token-PORT=T``
  (HttpOnly, SameSite=Strict); the page's websocket upgrade then carries the cookie. A raw client may give
  the token as ``ws://host:port/?token=T`` or as the same cookie. The page itself without a token is refused
  (403 with a line saying where the token is), so nobody sits at a "Connecting..." that can never connect.
* Every request's ``Host`` must be the address served (``127.0.0.1:PORT``, ``localhost:PORT``, ...): a page
  on a DNS-rebound name (``evil.example`` resolving to 127.0.0.1) is refused.
* An upgrade's ``Origin`` must be this server's own (``http://HOST:PORT``) or one given with
  ``--allow-origin``. A browser always sends one; a client that sends none is not a web page (it still needs
  the token).

The hook: viser calls ``websockets.asyncio.server.serve(ws_handler, ..., process_request=viser_http_server)``
on its own thread while ``ViserServer()`` starts; :func:`guarded_viser` wraps both arguments during that call
(a lock keeps two starts from interleaving). The wrapped handler filters what each connection receives
(:class:`MessageGuard`): only the message types the lab's page sends, each field of the type its
dataclass declares (finite numbers, bounded strings and containers), and GUI values checked by
:class:`GuiChecks` before viser casts and stores them. A refused message is answered to its client only (a
notification, and the field set back to the value in force); it never reaches viser or the loop.
"""

from __future__ import annotations

import dataclasses
import hmac
import http
import ipaddress
import math
import secrets
import socket
import threading
import time
import typing
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from typing import Any
from urllib.parse import parse_qs, urlsplit

from lab.errors import UserError

LOOPBACK = ("127.0.0.1", "localhost", "::1")
MAX_MESSAGE = 256 * 1024  # bytes; the page's largest message (a camera pose, a click) is well under 1 KiB
MAX_TEXT = 1000  # characters of a text field
MAX_ITEMS = 64  # items of a list or dict inside a message
SEED_MAX = 2**32 - 1


# -- access: Host, Origin, token ------------------------------------------------------------------------------


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text.strip("[]"))
        return True
    except ValueError:
        return False


@dataclasses.dataclass
class Access:
    """The access rules of one server: the address it serves, its token (None: ``--no-token``) and the extra
    origins allowed."""

    host: str
    port: int = 0
    token: str | None = dataclasses.field(default_factory=lambda: secrets.token_urlsafe(24))
    allow_origins: tuple[str, ...] = ()
    refused: list[str] = dataclasses.field(default_factory=list)  # the last refusals, for tests and the log
    log: Callable[[str], None] | None = None

    @property
    def cookie(self) -> str:
        return f"lab-token-{self.port}"  # cookies ignore the port: one name per port keeps two labs apart

    def names(self) -> set[str]:
        """Host names (without port) a request may be addressed to."""
        h = self.host.strip("[]")
        if h in LOOPBACK:
            return {"127.0.0.1", "localhost", "[::1]"}
        names = {_bracket(h)}
        if h in ("0.0.0.0", "::", ""):
            names |= {"127.0.0.1", "localhost", "[::1]", socket.gethostname(), socket.getfqdn()}
        return names

    def host_ok(self, value: str | None) -> bool:
        if not value:
            return False
        value = value.strip().lower()
        if value in {urlsplit(o).netloc for o in self.allow_origins}:  # a proxy that keeps its own Host
            return True
        if value.endswith("]") or ":" not in value:  # no port given: the default port
            name, port = value, "80"
        else:
            name, _, port = value.rpartition(":")
        if port != str(self.port):
            return False
        if name in {n.lower() for n in self.names()}:
            return True
        # listening on every interface: any IP literal is fine (a rebinding attack needs a name)
        return self.host.strip("[]") in ("0.0.0.0", "::", "") and _is_ip(name)

    def origin_ok(self, origin: str | None) -> bool:
        if origin is None:  # not a web page (browsers always send Origin on a websocket upgrade)
            return True
        origin = origin.strip().rstrip("/").lower()
        if origin in {o.rstrip("/").lower() for o in self.allow_origins}:
            return True
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and not parts.path and self.host_ok(parts.netloc)

    def token_of(self, request: Any) -> str | None:
        query = parse_qs(urlsplit(request.path).query)
        if query.get("token"):
            return query["token"][0]
        for header in request.headers.get_all("Cookie"):
            for part in header.split(";"):
                k, _, v = part.strip().partition("=")
                if k == self.cookie:
                    return v
        return None

    def token_ok(self, request: Any) -> bool:
        if self.token is None:
            return True
        given = self.token_of(request)
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def check(self, request: Any) -> str | None:
        """Why a request is refused, or None."""
        headers = request.headers
        for name in ("Host", "Origin", "Upgrade"):
            if len(headers.get_all(name)) > 1:
                return f"more than one {name} header"
        host = headers.get("Host")
        if not self.host_ok(host):
            return f"Host {_short(host)} is not this lab's address"
        if (headers.get("Upgrade") or "").lower() == "websocket":
            if not self.origin_ok(headers.get("Origin")):
                return f"Origin {_short(headers.get('Origin'))} is not this lab's page (see --allow-origin)"
            if not self.token_ok(request):
                return "no valid token (open the URL that `lab serve` printed)"
        elif urlsplit(request.path).path in ("", "/", "/index.html") and not self.token_ok(request):
            return "the page needs the lab's token: open the URL that `lab serve` printed"
        return None

    def _refuse(self, connection: Any, why: str) -> Any:
        self.refused.append(why)
        del self.refused[:-20]
        if self.log is not None:
            self.log(f"lab: refused a connection: {why}")
        return connection.respond(http.HTTPStatus.FORBIDDEN, f"lab: refused: {why}\n")

    def wrap_process_request(self, inner: Callable | None) -> Callable:
        """viser's HTTP handler behind the checks; the page load with the token sets the token cookie."""

        def process_request(connection: Any, request: Any) -> Any:
            try:
                why = self.check(request)
            except Exception as e:  # a request malformed in a way websockets let through
                why = f"malformed request ({type(e).__name__})"
            if why is not None:
                return self._refuse(connection, why)
            response = inner(connection, request) if inner is not None else None
            if response is not None:  # never inside another site's frame (clickjacking)
                response.headers["X-Frame-Options"] = "DENY"
                response.headers["Content-Security-Policy"] = "frame-ancestors 'none'"
            if (response is not None and self.token is not None and hmac.compare_digest(
                    (parse_qs(urlsplit(request.path).query).get("token") or [""])[0].encode(),
                    self.token.encode())):
                response.headers["Set-Cookie"] = (f"{self.cookie}={self.token}; Path=/; HttpOnly; "
                                                  f"SameSite=Strict")
            return response

        return process_request


_serve_lock = threading.Lock()


@contextmanager
def guarded_serve(access: Access, messages: MessageGuard):
    """While the block runs, websockets' ``serve`` (which viser calls on its thread) gets our checks."""
    import websockets.asyncio.server as wss

    with _serve_lock:
        original = wss.serve

        def serve(handler: Callable, *args: Any, process_request: Callable | None = None, **kw: Any) -> Any:
            return original(messages.wrap_handler(handler), *args,
                            process_request=access.wrap_process_request(process_request), **kw)

        wss.serve = serve
        try:
            yield
        finally:
            wss.serve = original


def guarded_viser(access: Access, messages: MessageGuard, **kwargs: Any):
    """A ``viser.ViserServer`` whose every connection goes through ``access`` and ``messages``."""
    import viser

    with guarded_serve(access, messages):
        server = viser.ViserServer(host=access.host, port=access.port, **kwargs)
    access.port = server.get_port()
    messages.server = server
    return server


# -- messages: types, shapes, GUI values -----------------------------------------------------------------------


def check_shape(value: Any, hint: Any, where: str) -> None:
    """``value`` as msgpack decoded it, against a message field's annotation (UserError if it does not fit)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        check_plain(value, where)
    elif origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        errors = []
        for a in args:
            try:
                check_shape(value, a, where)
                return
            except UserError as e:
                errors.append(str(e))
        raise UserError(errors[0] if errors else f"{where}: does not fit")
    elif hint is type(None):
        if value is not None:
            raise UserError(f"{where}: must be null")
    elif origin is typing.Literal:
        if not any(value == a and type(value) is type(a) for a in args):
            raise UserError(f"{where}: {_short(value)} is not one of {', '.join(map(repr, args))}")
    elif origin in (tuple, typing.Tuple):  # noqa: UP006
        if not isinstance(value, (list, tuple)) or len(value) > MAX_ITEMS:
            raise UserError(f"{where}: must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            for i, v in enumerate(value):
                check_shape(v, args[0], f"{where}[{i}]")
        else:
            if len(value) != len(args):
                raise UserError(f"{where}: must have {len(args)} items")
            for i, (v, a) in enumerate(zip(value, args, strict=True)):
                check_shape(v, a, f"{where}[{i}]")
    elif origin in (dict, typing.Dict):  # noqa: UP006
        if not isinstance(value, dict) or len(value) > MAX_ITEMS:
            raise UserError(f"{where}: must be a mapping")
        for k, v in value.items():
            check_shape(k, args[0] if args else str, f"{where} key")
            check_shape(v, args[1] if args else Any, f"{where}[{_short(k)}]")
    elif hint is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where}: must be true or false")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int) or abs(value) > 2**53:
            raise UserError(f"{where}: must be an integer")
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or \
                abs(value) > 1e12:
            raise UserError(f"{where}: must be a finite number")
    elif hint is str:
        if not isinstance(value, str) or len(value) > MAX_TEXT:
            raise UserError(f"{where}: must be a text of at most {MAX_TEXT} characters")
    else:
        check_plain(value, where)


def check_plain(value: Any, where: str, depth: int = 0) -> None:
    """Any value: bounded in size and depth, numbers finite."""
    if depth > 4:
        raise UserError(f"{where}: nested too deep")
    if value is None or isinstance(value, bool):
        return
    if isinstance(value, int):
        if abs(value) > 2**53:
            raise UserError(f"{where}: integer out of range")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise UserError(f"{where}: must be a finite number")
    elif isinstance(value, str):
        if len(value) > MAX_TEXT:
            raise UserError(f"{where}: text longer than {MAX_TEXT} characters")
    elif isinstance(value, (list, tuple)):
        if len(value) > MAX_ITEMS:
            raise UserError(f"{where}: more than {MAX_ITEMS} items")
        for v in value:
            check_plain(v, where, depth + 1)
    elif isinstance(value, dict):
        if len(value) > MAX_ITEMS:
            raise UserError(f"{where}: more than {MAX_ITEMS} items")
        for k, v in value.items():
            check_plain(k, where, depth + 1)
            check_plain(v, where, depth + 1)
    else:
        raise UserError(f"{where}: a {type(value).__name__} is not allowed")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: Any, label: str) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"{label}: {_short(value)} is not a number")
    if not math.isfinite(value):
        raise UserError(f"{label}: {_short(value)} is not a finite number")
    return value


def check_integer(value: Any, label: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (a float with no fractional part counts: a number input sends 3.0)."""
    v = _number(value, label)
    if isinstance(v, float) and not v.is_integer() or not lo <= v <= hi:
        raise UserError(f"{label} {_short(value)}: must be an integer in [{lo}, {hi}]")
    return int(v)


def check_number(value: Any, label: str, lo: float | None = None, hi: float | None = None) -> float:
    v = _number(value, label)
    if abs(v) > 1e15:  # no input of the lab takes such a number; viser's client shows it as garbage
        raise UserError(f"{label} {_short(value)}: out of range")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise UserError(f"{label} {_short(value)}: must be a number in [{lo_s}, {hi_s}]")
    return v


class GuiChecks:
    """What a client may set a GUI input to: a check per input type, and a stricter one per handle."""

    def __init__(self) -> None:
        self._strict: dict[str, Callable[[Any], Any]] = {}

    def expect(self, handle: Any, check: Callable[[Any], Any]) -> Any:
        """Check ``handle``'s values from clients with ``check`` (returns the value, or raises UserError)."""
        self._strict[handle._impl.uuid] = check
        return handle

    def check(self, handle: Any, value: Any) -> Any:
        import viser

        label = getattr(handle, "label", None) or type(handle).__name__
        strict = self._strict.get(handle._impl.uuid)
        if isinstance(handle, (viser.GuiButtonHandle,)):
            if not isinstance(value, bool):
                raise UserError(f"{label}: a button sends true or false")
        elif isinstance(handle, viser.GuiButtonGroupHandle) or isinstance(handle, viser.GuiDropdownHandle):
            if not isinstance(value, str) or value not in tuple(handle.options):
                raise UserError(f"{label}: {_short(value)} is not one of the choices")
        elif isinstance(handle, viser.GuiCheckboxHandle):
            if not isinstance(value, bool):
                raise UserError(f"{label}: must be checked or not (true or false)")
        elif isinstance(handle, viser.GuiTextHandle):
            if not isinstance(value, str) or len(value) > MAX_TEXT:
                raise UserError(f"{label}: must be a text of at most {MAX_TEXT} characters")
        elif isinstance(handle, (viser.GuiNumberHandle, viser.GuiSliderHandle)):
            lo, hi = handle.min, handle.max
            if isinstance(handle.value, int) and not isinstance(handle.value, bool):
                value = check_integer(value, label, -2**53 if lo is None else int(lo), 2**53 if hi is None
                                      else int(hi))
            else:
                value = float(check_number(value, label, lo, hi))
        else:
            raise UserError(f"{label}: this input takes no value from a page")
        return strict(value) if strict is not None else value


class MessageGuard:
    """Filters what every connection receives before viser handles it (see the module docstring)."""

    ALLOWED = ("GuiUpdateMessage", "ScenePointerMessage", "SceneNodeClickMessage", "TransformControlsUpdateMessage",
               "TransformControlsDragStartMessage", "TransformControlsDragEndMessage", "ViewerCameraMessage",
               "GuiButtonHoldMessage")

    def __init__(self, checks: GuiChecks | None = None) -> None:
        self.checks = checks or GuiChecks()
        self.server: Any = None  # the ViserServer, set by guarded_viser
        self.refused = 0  # messages refused since the start
        self.accepted = 0
        self.accepted_from: dict[str, int] = {}  # messages accepted, by the Origin of the connection
        self.last_refusal = ""
        self._told: dict[int, float] = {}  # client id -> when it was last told (a flood gets one note a second)
        self._hints: dict[type, dict[str, Any]] = {}

    def wrap_handler(self, inner: Callable) -> Callable:
        async def handler(connection: Any) -> None:
            recv = connection.recv

            async def guarded_recv(*args: Any, **kwargs: Any) -> Any:
                while True:
                    raw = await recv(*args, **kwargs)
                    if self.accept(connection, raw):
                        return raw

            connection.recv = guarded_recv
            await inner(connection)

        return handler

    def _fields(self, cls: type) -> dict[str, Any]:
        if cls not in self._hints:
            hints = typing.get_type_hints(cls)
            self._hints[cls] = {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}
        return self._hints[cls]

    def accept(self, connection: Any, raw: Any) -> bool:
        """True if ``raw`` may go on to viser (on viser's event loop thread, like viser's own handlers)."""
        try:
            message = self.parse(raw)
            if type(message).__name__ == "GuiUpdateMessage":
                if self._client(connection)[1] is None:  # viser would store it but run no callback
                    raise UserError("a page sends its camera before any value")
                self.gui_update(message)
        except UserError as e:
            self.refuse(connection, str(e), getattr(e, "handle", None))
            return False
        except Exception as e:  # whatever else a malformed message raises: refused the same way
            self.refuse(connection, f"malformed message ({type(e).__name__})", None)
            return False
        self.accepted += 1
        request = getattr(connection, "request", None)
        origin = str(request.headers.get("Origin", "(none)")) if request is not None else "(none)"
        if origin in self.accepted_from or len(self.accepted_from) < 100:
            self.accepted_from[origin] = self.accepted_from.get(origin, 0) + 1
        return True

    def parse(self, raw: Any) -> Any:
        from viser._messages import Message

        if not isinstance(raw, bytes):
            raise UserError("text frames are not part of the protocol")
        if len(raw) > MAX_MESSAGE:
            raise UserError(f"message of {len(raw)} bytes (at most {MAX_MESSAGE})")
        import msgspec

        try:
            mapping = msgspec.msgpack.decode(raw)
        except msgspec.DecodeError:
            raise UserError("not a MessagePack message") from None
        if not isinstance(mapping, dict) or mapping.get("type") not in self.ALLOWED:
            kind = mapping.get("type") if isinstance(mapping, dict) else type(mapping).__name__
            raise UserError(f"message type {_short(kind)} is not accepted from a page")
        cls = Message._subclass_from_type_string()[mapping["type"]]
        fields = self._fields(cls)
        given = {k: v for k, v in mapping.items() if k != "type"}
        missing = [k for k, f in ((f.name, f) for f in dataclasses.fields(cls)) if f.init and k not in given
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        extra = [k for k in given if k not in fields]
        if missing or extra:
            raise UserError(f"{cls.__name__}: fields {missing or extra} do not fit")
        for k, v in given.items():
            check_shape(v, fields[k], f"{cls.__name__}.{k}")
        try:
            return Message.deserialize(raw)
        except Exception as e:  # a shape the checks above let through but viser cannot build
            raise UserError(f"{cls.__name__}: malformed ({type(e).__name__})") from None

    def gui_update(self, message: Any) -> None:
        """A GUI value from a page: only ``value``, checked for that input."""
        handle = self.server.gui._gui_input_handle_from_uuid.get(message.uuid) if self.server else None
        if handle is None:
            raise UserError("no such input")
        if set(message.updates) != {"value"}:
            err = UserError(f"{handle.label}: a page may set only the value")
            err.handle = handle  # type: ignore[attr-defined]
            raise err
        try:
            value = self.checks.check(handle, message.updates["value"])
        except UserError as e:
            e.handle = handle  # type: ignore[attr-defined]
            raise
        message.updates["value"] = value

    def _client(self, connection: Any) -> tuple[int | None, Any]:
        """viser's client id and ClientHandle of a connection (None before its first camera message)."""
        if self.server is None:
            return None, None
        ws = self.server._websock_server
        client_id = next((cid for cid, conn in ws._live_connections.items() if conn is connection), None)
        return client_id, (self.server.get_clients().get(client_id) if client_id is not None else None)

    def refuse(self, connection: Any, why: str, handle: Any) -> None:
        """Tell the client that sent it (at most once a second), and show it the value in force again."""
        self.refused += 1
        self.last_refusal = why
        server = self.server
        if server is None:
            return
        ws = server._websock_server
        client_id, client = self._client(connection)
        if client is None:
            return
        if handle is not None and not handle._impl.is_button:
            from viser._messages import GuiUpdateMessage

            client._websock_connection.queue_message(GuiUpdateMessage(handle._impl.uuid,
                                                                      {"value": handle._impl.value}))
        now = time.monotonic()
        if now - self._told.get(client_id, -1e9) >= 1.0:
            self._told[client_id] = now
            for cid in [c for c in self._told if c not in ws._live_connections]:
                self._told.pop(cid, None)
            client.add_notification("Refused", why, color="red", auto_close_seconds=8.0)


# -- the listening address -------------------------------------------------------------------------------------


def probe_port(host: str, port: int, tries: int = 100) -> int:
    """The port to serve on: ``port`` if it can be bound on ``host``, else the next free one (a busy port);
    a UserError for an address that is not this machine's, a bad host name, or a port refused for
    permissions. viser itself would retry 1,000 ports silently (and hang if none binds)."""
    import errno

    if not 0 <= port <= 65535:
        raise UserError(f"--port {port}: must be in [0, 65535]")
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        raise UserError(f"--host {host}: not a valid address or known host name ({e})") from None
    family, *_, addr = infos[0]
    for p in (port,) if port == 0 else range(port, min(port + tries, 65536)):
        s = socket.socket(family, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((addr[0], p) + tuple(addr[2:]))
            return p
        except PermissionError:
            raise UserError(f"--port {p}: permission refused (ports below 1024 need root)") from None
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                continue
            if e.errno == errno.EADDRNOTAVAIL:
                raise UserError(f"--host {host}: not an address of this machine") from None
            if e.errno == errno.EACCES:
                raise UserError(f"--port {p}: permission refused (ports below 1024 need root)") from None
            raise UserError(f"--host {host} --port {p}: cannot listen: {e.strerror}") from None
        finally:
            s.close()
    raise UserError(f"--port {port}: it and the next {tries - 1} ports are busy")


def origins(values: Iterable[str]) -> tuple[str, ...]:
    """``--allow-origin`` values: scheme://host[:port], nothing else."""
    out = []
    for v in values:
        p = urlsplit(v.strip())
        if p.scheme not in ("http", "https") or not p.netloc or p.path not in ("", "/") or p.query:
            raise UserError(f"--allow-origin {v!r}: must look like http://host:port")
        out.append(f"{p.scheme}://{p.netloc}".lower())
    return tuple(out)
