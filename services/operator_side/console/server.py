"""The operator console's web server: one page, live data over a websocket, stop/resume to the robot.

    teleop operator --source synthetic --script demo --console --console-port 8080
    teleop demo --console --console-port 8080        # prints "operator console: http://127.0.0.1:8080/"

Served by the operator-side service on 127.0.0.1 by default (aiohttp, no build step: the page is
static/index.html + console.js + console.css). The server subscribes to what the page shows
(observations, the operator's frames when the source is a video, recognitions, robot state and
camera, heartbeats, liveliness) and feeds a `ConsoleModel`; recognitions, robot state and camera
it takes from the operator's own subscriptions (`Feedback.listen`), so each is decoded once in
the process. Each connected page gets:

- one `hello` JSON message with the graph layout (nodes, edges) to draw the skeleton with;
- a `state` JSON snapshot at `UI_HZ` (see model.py for its fields);
- binary messages `[channel, encoding, jpeg/png bytes...]` with the newest robot camera image
  (channel 1) and operator frame (channel 2) whenever a newer one exists; a slow page simply
  gets fewer images, never a backlog.

The page sends `{"type": "control", "action": "stop" | "resume"}`; the server publishes an
ActionCommand with origin "operator" on `operator/control` (reliable) three times 50 ms apart
(level-triggered, same id: the robot applies it once). `POST /api/control {"action": ...}` does
the same without a browser, `GET /api/state` returns the current snapshot.

A page outlives the services behind it: when the recognizer or robot restarts, the snapshot
marks it offline (liveliness token gone or heartbeats silent) and its data stale, and shows it
again when it comes back; when the operator service itself restarts, the page reconnects.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from aiohttp import WSMsgType, web

from services.operator_side.console.model import ConsoleModel
from services.operator_side.settings import OperatorSettings
from shared import keys
from shared.layout import FRAME_LAYOUT
from shared.logs import RateLimitedLog
from shared.schemas import (
    ActionCommand,
    CameraFrame,
    Frame,
    Heartbeat,
    Observation,
    Recognition,
    Request,
    RobotState,
)
from shared.service import ServiceContext
from shared.transport import TransportError

if TYPE_CHECKING:
    from services.operator_side.service import Feedback

log = logging.getLogger("teleop.console")

STATIC = Path(__file__).resolve().parent / "static"
UI_HZ = 20.0
CHANNEL_ROBOT_CAMERA = 1
CHANNEL_OPERATOR_FRAME = 2
ENCODINGS = {"jpeg": 0, "png": 1}
CONTROL_REPEATS = 3
CONTROL_GAP_S = 0.05
CONTROL_TTL_S = 2.0
PING_PERIOD_S = 2.0
ROUTER_CHECK_S = 0.5
PING_METHOD = "joint_names"  # the cheapest Intera Limb call: the reply's content is not used


async def _no_cache(request: web.Request, response: web.StreamResponse) -> None:
    """Revalidate the page's files every load, so an updated console is never half old; and no
    other site may frame the page (a framed RESUME button can be clicked through a decoy)."""
    response.headers["Cache-Control"] = "no-cache"
    response.headers["X-Frame-Options"] = "DENY"
    response.headers["Content-Security-Policy"] = "frame-ancestors 'none'"


LOOPBACK_NAMES = frozenset(("127.0.0.1", "localhost", "::1"))


def _hostname(value: str) -> str:
    """The host name of a Host header or an Origin ("http://[::1]:8080" -> "::1")."""
    netloc = value.split("://", 1)[-1].split("/", 1)[0]
    if netloc.startswith("["):
        return netloc[1 : netloc.find("]")].lower()
    return netloc.rsplit(":", 1)[0].lower() if netloc.count(":") == 1 else netloc.lower()


def request_guard(allowed_hosts: frozenset[str]) -> Callable:
    """Middleware that keeps other web sites out of a console that moves a robot.

    The console binds to loopback, but the browser on that machine visits other sites too: any
    page could POST a "text/plain" RESUME to /api/control (no CORS pre-check for that) or open
    the /ws websocket (browsers apply no same-origin rule to websockets), and a domain that
    re-resolves to 127.0.0.1 (DNS rebinding) is same-origin to the browser. So the Host must name
    this machine or the configured host, an Origin (what browsers send cross-site) must be one
    of those too, and a control must be `application/json`, which a cross-site page can only
    send after a CORS pre-check this server never grants."""

    @web.middleware
    async def guard(request: web.Request, handler: Callable) -> web.StreamResponse:
        host = _hostname(request.headers.get("Host", ""))
        if host not in allowed_hosts:
            return web.json_response({"error": f"host {host!r} not allowed"}, status=403)
        origin = request.headers.get("Origin")
        if origin is not None and (
            not origin.startswith(("http://", "https://")) or _hostname(origin) not in allowed_hosts
        ):
            return web.json_response({"error": f"cross-site request from {origin!r} refused"}, status=403)
        if request.method == "POST" and request.content_type != "application/json":
            return web.json_response({"error": "a control must be sent as application/json"}, status=415)
        return await handler(request)

    return guard


TOKEN_COOKIE = "teleop_console_token"


def console_token(settings: OperatorSettings) -> str | None:
    """The token the console requires: the configured one, else a fresh one when bound off
    loopback (anyone on that network could otherwise watch the operator and stop or resume the
    robot), else None (loopback: unchanged, only this machine reaches it)."""
    if settings.console_token is not None:
        return settings.console_token
    if settings.console_host.lower() in LOOPBACK_NAMES:
        return None
    import secrets

    return secrets.token_urlsafe(24)


def token_guard(token: str) -> Callable:
    """Middleware: every request (page, static files, websocket, /api/*) must carry the token,
    as `?token=` (the URL printed at start; the page's answer then sets a same-site cookie, which
    the page's websocket and controls carry), the cookie, or `Authorization: Bearer <token>`;
    401 otherwise. Compared in constant time."""
    import hmac

    want = token.encode()

    @web.middleware
    async def guard(request: web.Request, handler: Callable) -> web.StreamResponse:
        auth = request.headers.get("Authorization", "")
        given = [
            request.query.get("token", ""),
            request.cookies.get(TOKEN_COOKIE, ""),
            auth[7:] if auth.startswith("Bearer ") else "",
        ]
        if not any(g and hmac.compare_digest(g.encode(), want) for g in given):
            return web.json_response(
                {"error": "console token required (see the operator's start-up log)"}, status=401
            )
        response = await handler(request)
        if request.query.get("token") and isinstance(response, web.Response | web.FileResponse):
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="Strict", path="/")
        return response

    return guard


def _parse_json(raw: bytes | str) -> dict:
    """A JSON object from a page or a client, or ValueError (a 400, never a 500 or a dropped socket)."""
    try:
        body = json.loads(raw)
    except (ValueError, RecursionError) as exc:  # RecursionError: '[[[[...' nested too deep
        raise ValueError(f"not JSON: {type(exc).__name__}") from None
    if not isinstance(body, dict):
        raise ValueError(f"expected a JSON object, got {type(body).__name__}")
    return body


class Console:
    """The console of one operator service: start() serves it, stop() closes pages and server."""

    def __init__(
        self, ctx: ServiceContext, settings: OperatorSettings, feedback: Feedback | None = None
    ) -> None:
        self.ctx = ctx
        self.settings = settings
        # The operator's status-line Feedback: when given, the console reads recognition, robot
        # state and camera from its subscriptions instead of subscribing (and decoding) again.
        self.feedback = feedback
        self.model = ConsoleModel(node_names=FRAME_LAYOUT.nodes, edges=FRAME_LAYOUT.edges)
        self.url = ""
        self.token: str | None = None  # set by start(): see console_token
        self._runner: web.AppRunner | None = None
        self._tasks: list[asyncio.Task] = []
        self._pages: set[web.WebSocketResponse] = set()
        self._feed_log = RateLimitedLog(log, 5.0)
        self._images: dict[int, tuple[int, int, bytes]] = {}  # channel -> (seq, encoding, data)
        self._image_seq = itertools.count()
        self._ids = itertools.count(1)
        self._epoch = int(time.time() * 1000)
        self._control_pub = ctx.transport.publisher(keys.OPERATOR_CONTROL, reliable=True)
        self._repeats: asyncio.Task | None = None

    # lifecycle --------------------------------------------------------------------------------
    async def start(self) -> None:
        t = self.ctx.transport
        for name in t.peers:
            self.model.on_peer(name, True)
        t.watch_peers(self.model.on_peer)
        shared = {
            "recognition": (keys.RECOGNITION, Recognition, self.model.on_recognition),
            "state": (keys.STATE, RobotState, self.model.on_state),
            "camera": (keys.CAMERA, CameraFrame, self._on_camera),
        }
        self._tasks = []
        for attr, (stream, msg_type, handle) in shared.items():
            if self.feedback is not None:
                self.feedback.listen(attr, handle)
            else:
                self._tasks.append(self._follow(stream, msg_type, handle))
        self._tasks += [
            self._follow(keys.OBSERVATION, Observation, self.model.on_observation),
            self._follow(keys.FRAME, Frame, self._on_frame),
            self._follow(keys.HEARTBEAT.format(service="*"), Heartbeat, self.model.on_heartbeat, maxsize=16),
            asyncio.create_task(self._ping_robot(), name="console-ping"),
            asyncio.create_task(self._watch_router(), name="console-router"),
        ]
        allowed = (
            LOOPBACK_NAMES
            | {self.settings.console_host.lower()}
            | {h.lower() for h in self.settings.console_allowed_hosts}
        )
        self.token = console_token(self.settings)
        middlewares = [request_guard(frozenset(allowed))]
        if self.token is not None:
            middlewares.append(token_guard(self.token))
        app = web.Application(middlewares=middlewares)
        app.on_response_prepare.append(_no_cache)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/state", self._api_state)
        app.router.add_post("/api/control", self._api_control)
        app.router.add_static("/static/", STATIC, show_index=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.settings.console_host, self.settings.console_port)
        try:
            await site.start()
        except OSError as exc:  # a ValueError: the service reports it as bad input (rc 2), no traceback
            raise ValueError(
                f"operator console cannot listen on {self.settings.console_host}:{self.settings.console_port}"
                f" ({exc.strerror or exc}); choose another --console-port or --no-console"
            ) from None
        port = self._runner.addresses[0][1] if self._runner.addresses else self.settings.console_port
        self.url = f"http://{self.settings.console_host}:{port}/"
        if self.token is not None:
            self.url += f"?token={self.token}"
        log.info("operator console: %s%s", self.url, "" if self.token is None else " (token required)")

    async def stop(self) -> None:
        tasks = [*self._tasks, *([self._repeats] if self._repeats is not None else [])]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        closing = [ws.close(code=1001, message=b"operator stopping") for ws in list(self._pages)]
        if closing:  # do not wait long for pages to answer the close: the service is stopping
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.gather(*closing, return_exceptions=True), 0.5)
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        log.info("console stopped")

    # data in ----------------------------------------------------------------------------------
    def _follow(
        self, stream: str, msg_type: type, handle: Callable[[Any], None], maxsize: int | None = None
    ) -> asyncio.Task:
        sub = self.ctx.transport.subscribe(stream, msg_type, policy="latest", maxsize=maxsize)

        async def loop() -> None:
            async for msg in sub:
                try:
                    handle(msg)
                except Exception:  # one odd message must not freeze the page
                    log.exception("console could not take a message from %s", stream)

        return asyncio.create_task(loop(), name=f"console-{stream}")

    def _on_camera(self, cam: CameraFrame) -> None:
        self.model.on_camera(cam)
        self._images[CHANNEL_ROBOT_CAMERA] = (next(self._image_seq), ENCODINGS[cam.encoding], cam.data)

    def _on_frame(self, frame: Frame) -> None:
        if frame.encoding not in ENCODINGS:
            return  # raw bgr8 frames are not for the browser
        self.model.on_frame()
        self._images[CHANNEL_OPERATOR_FRAME] = (next(self._image_seq), ENCODINGS[frame.encoding], frame.data)

    async def _watch_router(self) -> None:
        """The router has no liveliness token: it is online while our session has a link to one."""
        info = self.ctx.transport.session.info
        while True:
            self.model.on_peer("router", bool(list(info.routers_zid())))
            await asyncio.sleep(ROUTER_CHECK_S)

    async def _ping_robot(self) -> None:
        """Round trip console -> robot API queryable -> console; any answer (even an error) counts."""
        t = self.ctx.transport
        while True:
            await asyncio.sleep(PING_PERIOD_S)
            if "robot" not in t.peers:
                self.model.on_round_trip(None)
                continue
            t0 = time.perf_counter()
            try:
                await t.request(
                    keys.ROBOT_API, Request(session=t.session_id, method=PING_METHOD), timeout=1.0
                )
            except TransportError:
                self.model.on_round_trip(None)
                continue
            self.model.on_round_trip(time.perf_counter() - t0)

    # control out ------------------------------------------------------------------------------
    async def send_control(self, action: str) -> int:
        """Publish stop/resume to the robot now (three copies, one id); returns the command id."""
        if action not in ("stop", "resume"):
            raise ValueError(f"control action must be stop or resume, got {action!r}")
        command_id = next(self._ids)
        now = time.time()
        cmd = ActionCommand(
            session=self.ctx.transport.session_id,
            command_id=command_id,
            action=action,  # type: ignore[arg-type]
            issued_time=now,
            ttl_s=CONTROL_TTL_S,
            origin="operator",
            reason=f"console {action} button",
            epoch=self._epoch,
        )
        self.model.on_control_sent(action, command_id, now)
        log.info("console %s: command %d on %s", action, command_id, keys.OPERATOR_CONTROL)
        # The first copy goes out at once, the repeats in the background: a STOP used to wait
        # 100 ms behind each control queued before it. A newer control supersedes the repeats
        # of an older one (a resume's repeats must not follow a stop).
        self._control_pub.put(cmd)
        if self._repeats is not None:
            self._repeats.cancel()
        self._repeats = asyncio.create_task(self._repeat(cmd), name="console-control-repeats")
        return command_id

    async def _repeat(self, cmd: ActionCommand) -> None:
        for _ in range(CONTROL_REPEATS - 1):
            await asyncio.sleep(CONTROL_GAP_S)
            self._control_pub.put(cmd)

    # http -------------------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _api_state(self, request: web.Request) -> web.Response:
        return web.json_response(self.model.snapshot())

    async def _api_control(self, request: web.Request) -> web.Response:
        try:
            body = _parse_json(await request.read())
            command_id = await self.send_control(str(body.get("action", "")))
        except (ValueError, AttributeError) as exc:
            return web.json_response({"error": str(exc)}, status=400)
        return web.json_response({"command_id": command_id})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self._pages.add(ws)
        log.info("console page connected (%d open)", len(self._pages))
        sender = None
        try:
            try:
                await ws.send_str(json.dumps(self.model.hello(self.ctx.transport.session_id)))
            except ConnectionResetError:  # the page went away during the handshake
                return ws
            sender = asyncio.create_task(self._feed(ws), name="console-feed")
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await self._on_page_message(ws, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            if sender is not None:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
            self._pages.discard(ws)
            log.info("console page disconnected (%d open)", len(self._pages))
        return ws

    async def _on_page_message(self, ws: web.WebSocketResponse, data: str) -> None:
        try:
            msg = _parse_json(data)
            if msg.get("type") != "control":
                raise ValueError(f"unknown message type {msg.get('type')!r}")
            command_id = await self.send_control(str(msg.get("action")))
        except (ValueError, AttributeError) as exc:
            await ws.send_str(json.dumps({"type": "error", "error": str(exc)}))
            return
        await ws.send_str(
            json.dumps({"type": "control_sent", "action": msg["action"], "command_id": command_id})
        )

    async def _feed(self, ws: web.WebSocketResponse) -> None:
        """Snapshots at UI_HZ and each channel's newest image, never more than the page takes."""
        sent: dict[int, int] = {}
        period = 1.0 / UI_HZ
        with contextlib.suppress(ConnectionResetError, RuntimeError):
            while not ws.closed:
                t0 = time.monotonic()
                try:
                    text = json.dumps(self.model.snapshot(), allow_nan=False)
                except ValueError as exc:  # a value the page cannot take: skip this snapshot, say so
                    self._feed_log.warning("console snapshot not sent: %s", exc)
                    await asyncio.sleep(period)
                    continue
                await ws.send_str(text)
                for channel, (seq, enc, data) in list(self._images.items()):
                    if sent.get(channel) != seq:
                        await ws.send_bytes(bytes((channel, enc)) + data)
                        sent[channel] = seq
                await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))
