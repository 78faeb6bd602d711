"""The board's web server (aiohttp): the page, its WebSocket, and the library's clips.

Routes: ``/`` the page and ``/static/<file>`` its script and style (from the package: no
build step, nothing from the internet); ``/ws`` the WebSocket that sends the page every
performer's card and pose as they change; ``/clip?id=`` a library clip's motion as the
page draws it (:func:`mocaprec.engine.pose.pose_view`, at most :data:`CLIP_FPS` frames a
second, its matched frames marked), read from the clip's source the first time it is
asked for; ``/source?id=`` that source file, to download (only sources of the library's
clips are served).

Cheap for what feeds it: each page has one sender task that wakes :data:`POSE_FPS` times
a second, sends the poses that changed and, every third wake, the cards that changed
(:data:`CARD_FPS` a second at most a performer), whatever the rate of the events; a page
that reads slower is sent its performers' latest state when it reads again, and one that
stops reading for :data:`SEND_TIMEOUT` seconds is closed. Nothing queues for a page.

Safe: on loopback by default; on any other address every route asks for the token (a
``token`` query parameter: the URL printed on start holds it). The WebSocket takes only
a page of its own origin (a browser always says its page's origin). The page writes
every name and label as text, never as markup.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import logging
import secrets
from collections import OrderedDict
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np
from aiohttp import WSMsgType, web

from mocaprec.board.state import BoardState
from mocaprec.engine.clip import load_clip
from mocaprec.engine.errors import MocapError, TransportError
from mocaprec.engine.library import Library
from mocaprec.engine.pose import BONES, pose_view
from mocaprec.engine.skeleton import MODEL_JOINTS

log = logging.getLogger("mocaprec.board")

#: poses a second a page is sent at most (a performer's, whatever the frame rate in)
POSE_FPS = 30
#: card updates a second a page is sent at most, a performer
CARD_FPS = 10
#: seconds a page may take to read one update before it is closed, and that its close
#: handshake may take
SEND_TIMEOUT = 5.0
CLOSE_WAIT = 2.0
#: a library clip's motion as sent to the page: frames a second at most, and the seconds
#: of its source before and after the matched frames
CLIP_FPS = 30.0
CLIP_CONTEXT = 1.0
#: clips' motions kept in memory once read (the sources re-read past it)
CLIPS_KEPT = 32
#: the page's files (nothing else is served from the package)
STATIC = {"board.js": "text/javascript", "board.css": "text/css"}


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ClipMotions:
    """A library's clips as the page draws them, read from their sources on demand."""

    def __init__(self, library: Library | None, library_path: str | Path | None = None) -> None:
        self.library = library
        self.folder = Path(library_path).resolve().parent if library_path else None
        self._ids: dict[str, int] | None = None
        self._kept: OrderedDict[str, dict] = OrderedDict()

    def index(self, clip_id: str) -> int | None:
        """The clip's index in the library (the id map is made on the first ask)."""
        if self.library is None:
            return None
        if self._ids is None:
            clips = self.library.clips
            self._ids = {clips.id(k): k for k in range(len(clips))}
        return self._ids.get(clip_id)

    def source(self, clip_id: str) -> Path | None:
        """The clip's source file, where it is found (as given, or beside the library)."""
        k = self.index(clip_id)
        if k is None:
            return None
        assert self.library is not None
        given = Path(self.library.clips[k].source)
        for path in (given, *((self.folder / given,) if self.folder else ())):
            if path.is_file():
                return path
        return None

    def motion(self, clip_id: str) -> dict:
        """The clip's frames in the figure's frame (``frames``: lists of 16 [x, y, z]) with
        :data:`CLIP_CONTEXT` seconds around them, ``window`` the matched frames' range."""
        if clip_id in self._kept:
            self._kept.move_to_end(clip_id)
            return self._kept[clip_id]
        k = self.index(clip_id)
        if k is None:
            raise KeyError(clip_id)
        assert self.library is not None
        info = self.library.clips[k]
        path = self.source(clip_id)
        if path is None:
            raise FileNotFoundError(f"{info.source}: not found (where the library was built)")
        clip = load_clip(path, self.library.scheme)
        fps = clip.body.fps
        step = max(1, round(fps / CLIP_FPS))
        context = round(CLIP_CONTEXT * fps)
        first = max(0, info.start - context)
        last = min(clip.motion.n_frames, info.start + info.frames + context)
        view = pose_view(clip.model_positions[first:last:step], clip.body.up, clip.body.scale)
        doc = {
            "clip": clip_id,
            "label": info.label,
            "fps": fps / step,
            "frames": np.round(view.astype(np.float64), 3).tolist(),
            "window": [(info.start - first) // step, (info.start + info.frames - first) // step],
        }
        self._kept[clip_id] = doc
        while len(self._kept) > CLIPS_KEPT:
            self._kept.popitem(last=False)
        return doc


class Board:
    """The board on ``host:port`` (port 0 takes a free one: :attr:`url` says which),
    showing ``state``; ``link`` says how the board hears the service (shown on the page).
    Off loopback a ``token`` is required (one is made when none is given)."""

    def __init__(
        self,
        state: BoardState,
        clips: ClipMotions | None = None,
        host: str = "127.0.0.1",
        port: int = 8765,
        token: str | None = None,
        link: Callable[[], str] = lambda: "",
    ) -> None:
        self.state = state
        self.clips = clips or ClipMotions(None)
        self.host, self.port = host, port
        self.token = token if token or is_loopback(host) else secrets.token_urlsafe(16)
        self.link = link
        self.pages = 0  # open WebSockets
        self.closed_slow = 0  # pages closed for not reading
        self._runner: web.AppRunner | None = None

    @property
    def url(self) -> str:
        """The page's address (with the token, where one is asked for)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    async def __aenter__(self) -> Board:
        app = web.Application(middlewares=[self._guard])
        app.add_routes([
            web.get("/", self._page),
            web.get("/static/{name}", self._static),
            web.get("/ws", self._socket),
            web.get("/clip", self._clip),
            web.get("/source", self._source),
        ])  # fmt: skip
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise TransportError(
                f"cannot serve the board on {self.host}:{self.port}: {exc}"
            ) from exc
        if self.port == 0:
            self.port = self._runner.addresses[0][1]
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._runner is not None:
            await self._runner.cleanup()

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        if self.token and not hmac.compare_digest(request.query.get("token", ""), self.token):
            return web.Response(
                status=403, text="this board asks for its token (the URL it printed)"
            )
        if not self.token and not is_loopback(_host_name(request.host)):
            # a board without a token answers only to its loopback names: a page elsewhere
            # whose name was made to point at 127.0.0.1 (DNS rebinding) is refused
            return web.Response(status=403, text="this board answers on its loopback address")
        return await handler(request)

    async def _page(self, request: web.Request) -> web.Response:
        return web.Response(text=_read("index.html"), content_type="text/html")

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        return web.Response(text=_read(name), content_type=STATIC[name])

    async def _clip(self, request: web.Request) -> web.Response:
        clip_id = request.query.get("id", "")
        try:
            doc = await asyncio.to_thread(self.clips.motion, clip_id)
        except KeyError:
            raise web.HTTPNotFound(text=f"no clip {clip_id[:200]!r} in the library") from None
        except (OSError, MocapError) as exc:
            raise web.HTTPNotFound(text=str(exc)[:500]) from None
        return web.json_response(doc)

    async def _source(self, request: web.Request) -> web.StreamResponse:
        path = self.clips.source(request.query.get("id", ""))
        if path is None:
            raise web.HTTPNotFound(text="no such clip, or its source is not where it was")
        return web.FileResponse(
            path, headers={"Content-Disposition": f'attachment; filename="{path.name}"'}
        )

    async def _socket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.host}":
            raise web.HTTPForbidden(text="a page of another origin")
        # no compression: a loopback or studio network has the bandwidth, the service not the
        # CPU; a close handshake a stalled page never answers waits CLOSE_WAIT at most
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096, compress=False,
                                   timeout=CLOSE_WAIT)  # fmt: skip
        await ws.prepare(request)
        self.pages += 1
        sender = asyncio.create_task(self._send(ws))
        try:
            async for msg in ws:  # the page says nothing the board needs: read to the close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
            self.pages -= 1
        return ws

    async def _send(self, ws: web.WebSocketResponse) -> None:
        """The page's updates: what changed since it was last sent, at most POSE_FPS a second."""
        hello = {"type": "hello", "joints": list(MODEL_JOINTS), "bones": [list(b) for b in BONES],
                 "library": self.clips.library is not None}  # fmt: skip
        await ws.send_str(json.dumps(hello))
        versions: dict[str, int] = {}
        poses: dict[str, int] = {}
        tick = 0
        while not ws.closed:
            cards = tick % (POSE_FPS // CARD_FPS) == 0
            update = self._changes(versions, poses, cards)
            if cards:
                update["link"] = self.link()
                update["now"] = round(self.state.now(), 3)
            if update["poses"] or cards:
                try:
                    await asyncio.wait_for(ws.send_str(self._message(update)), SEND_TIMEOUT)
                except (TimeoutError, ConnectionError):
                    self.closed_slow += 1
                    with contextlib.suppress(TimeoutError, ConnectionError):
                        await asyncio.wait_for(ws.close(drain=False), CLOSE_WAIT)
                    return
            tick += 1
            await asyncio.sleep(1 / POSE_FPS)

    def _changes(self, versions: dict[str, int], poses: dict[str, int], cards: bool) -> dict:
        """The cards (when ``cards``) and poses that changed since this page's last update;
        ``versions``/``poses`` updated to what it is sent."""
        out: dict = {"type": "update", "poses": {}}
        if cards:
            out["cards"] = []
            out["gone"] = [p for p in versions if p not in self.state.cards]
            for p in out["gone"]:
                versions.pop(p)
                poses.pop(p, None)
        for p, c in self.state.cards.items():
            if cards and versions.get(p) != c.version:
                versions[p] = c.version
                out["cards"].append(self.state.card(p))
            if c.pose is not None and poses.get(p) != c.pose_version:
                poses[p] = c.pose_version
                out["poses"][p] = self.state.pose_json(p)
        return out

    @staticmethod
    def _message(update: dict) -> str:
        """The update as JSON, its poses' JSON (made once for every page) spliced in."""
        poses = update.pop("poses")
        head = json.dumps(update, separators=(",", ":"))
        inner = ",".join(f"{json.dumps(p)}:{pose}" for p, pose in poses.items())
        return f'{head[:-1]},"poses":{{{inner}}}}}'


def _host_name(host: str) -> str:
    """The name in a Host header (``127.0.0.1:8765``, ``[::1]:8765``, ``localhost``)."""
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _read(name: str) -> str:
    return resources.files("mocaprec.board").joinpath("static", name).read_text()
