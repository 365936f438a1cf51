"""The operator console bound off loopback requires its token (a real operator process)."""

from __future__ import annotations

import re

import aiohttp
import pytest

from services.operator_side.console.server import console_token
from services.operator_side.settings import OperatorSettings
from tests.helpers import RouterProc, free_port, spawn, stop_proc, wait_for_line

pytestmark = pytest.mark.slow


def test_a_token_only_off_loopback_unless_one_is_set() -> None:
    assert console_token(OperatorSettings(console_host="127.0.0.1")) is None
    assert console_token(OperatorSettings(console_host="localhost")) is None
    made = console_token(OperatorSettings(console_host="0.0.0.0"))
    assert made and len(made) >= 24 and made != console_token(OperatorSettings(console_host="0.0.0.0"))
    assert console_token(OperatorSettings(console_token="x" * 16)) == "x" * 16


async def test_the_console_off_loopback_answers_401_without_its_token(router: RouterProc) -> None:
    port = free_port()
    proc = spawn(
        ["-m", "services.cli", "operator", "--connect", router.endpoint, "--session-id", "tok",
         "--source", "synthetic", "--loop", "--console", "--console-host", "0.0.0.0",
         "--console-port", str(port)]
    )  # fmt: skip
    try:
        line = wait_for_line(proc, "operator console:", timeout=90)
        token = re.search(r"\?token=([A-Za-z0-9_-]+)", line).group(1)  # type: ignore[union-attr]
        base = f"http://127.0.0.1:{port}"
        # unsafe=True: keep cookies from an IP address, as browsers do (aiohttp's default jar does not)
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
            for method, path in (("GET", "/"), ("GET", "/api/state"), ("GET", "/static/console.js")):
                async with http.request(method, base + path) as r:
                    assert r.status == 401, path
            async with http.post(base + "/api/control", json={"action": "stop"}) as r:
                assert r.status == 401
            async with http.get(base + "/ws") as r:
                assert r.status == 401
            wrong = {"Authorization": "Bearer " + "x" * len(token)}
            async with http.post(base + "/api/control", json={"action": "stop"}, headers=wrong) as r:
                assert r.status == 401
            async with http.get(base + "/?token=" + "y" * len(token)) as r:
                assert r.status == 401
            # with it: the page (which sets the cookie), then the websocket and the controls carry it
            async with http.get(f"{base}/?token={token}") as r:
                assert r.status == 200 and "<html" in (await r.text()).lower()
                assert "HttpOnly" in r.headers["Set-Cookie"] and "SameSite=Strict" in r.headers["Set-Cookie"]
            async with http.get(base + "/api/state") as r:
                assert r.status == 200  # by the cookie
            ws = await http.ws_connect(base + "/ws")
            await ws.close()
        async with aiohttp.ClientSession() as http:  # no cookie: the bearer header
            bearer = {"Authorization": f"Bearer {token}"}
            async with http.post(base + "/api/control", json={"action": "resume"}, headers=bearer) as r:
                assert r.status == 200 and "command_id" in await r.json()
    finally:
        stop_proc(proc)
