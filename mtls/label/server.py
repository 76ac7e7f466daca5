"""The local web application of ``mtls label``: Starlette routes served by uvicorn on 127.0.0.1 only.

Every request must carry the session's token (a random 32-byte URL-safe string, :func:`new_token`): in the
``token`` query parameter of the page's address, or the ``X-Mtls-Token`` header the page sends with each call.
A request is refused with 403 when it lacks the token, names another host than the server's own address
(``Host``: DNS rebinding), or comes from another origin (an ``Origin`` header other than the server's); a body
that is not a JSON object of the expected fields gets 400 or 422; an action made against an older revision
(another tab wrote first) gets 409 with the current state. Files are served only from the labels folder:
a path that leaves it (``..``, an absolute path, a link out) gets 404.

Routes: ``GET /`` the page; ``GET /api/state``; ``GET /api/candidate?id=N``; ``GET /api/crop?cand=N`` or
``?at=x,y,z``; ``GET /api/overview``; ``GET /api/misses``; ``POST /api/action`` (one action, see
:mod:`mtls.label.state`); ``POST /api/save``; ``GET /files/NAME`` (an output of the labels folder).
"""

from __future__ import annotations

import hmac
import json
import logging
import secrets
import socket
from importlib import resources
from pathlib import Path
from typing import Any

from mtls.label.journal import StaleRevision
from mtls.label.session import Session
from mtls.label.state import ActionError

__all__ = ["make_app", "new_token", "bind", "serve", "MAX_BODY_BYTES"]

log = logging.getLogger(__name__)

MAX_BODY_BYTES = 1 << 20  #: the largest request body accepted (an action is a few hundred bytes)


def new_token() -> str:
    """A random token for one session (256 bits)."""
    return secrets.token_urlsafe(32)


def page_html() -> str:
    """The page (one HTML file, every script and style inline)."""
    return resources.files("mtls.label").joinpath("page.html").read_text(encoding="utf-8")


def make_app(session: Session, token: str, port: int) -> Any:
    """The Starlette application of ``session`` guarded by ``token`` for a server on 127.0.0.1:``port``."""
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
    from starlette.routing import Route

    hosts = {f"127.0.0.1:{port}", f"localhost:{port}"}
    origins = {f"http://{h}" for h in hosts}
    page = page_html()

    def refuse(status: int, message: str) -> Response:
        return JSONResponse({"error": message}, status_code=status)

    def guard(request: Request) -> Response | None:
        if request.headers.get("host", "") not in hosts:
            return refuse(403, "this server answers only at its own address (127.0.0.1)")
        origin = request.headers.get("origin")
        if origin is not None and origin not in origins:
            return refuse(403, f"requests from {origin} are refused")
        given = request.headers.get("x-mtls-token") or request.query_params.get("token") or ""
        if not hmac.compare_digest(given.encode(), token.encode()):
            return refuse(403, "missing or wrong token: open the address mtls label printed")
        return None

    def guarded(handler: Any) -> Any:
        async def endpoint(request: Request) -> Response:
            bad = guard(request)
            if bad is not None:
                return bad
            try:
                return await handler(request)
            except StaleRevision as exc:
                return JSONResponse({"error": str(exc), "state": session.summary()}, status_code=409)
            except ActionError as exc:
                return refuse(422, str(exc))
        return endpoint

    async def index(request: Request) -> Response:
        return HTMLResponse(page, headers={"Cache-Control": "no-store", "Content-Security-Policy":
                                           "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
                                           "connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'"})

    async def state(request: Request) -> Response:
        return JSONResponse(dict(session.summary(), stem=session.stem, model=session.model_path is not None))

    def int_param(request: Request, name: str) -> int:
        try:
            return int(request.query_params[name])
        except (KeyError, ValueError):
            raise ActionError(f"{name}: expected an integer query parameter") from None

    async def candidate(request: Request) -> Response:
        cid = int_param(request, "id")
        if cid not in session.state.candidates:
            raise ActionError(f"id: no candidate {cid}")
        return JSONResponse(session.candidate_info(cid))

    async def crop(request: Request) -> Response:
        if "cand" in request.query_params:
            cid = int_param(request, "cand")
            if cid not in session.state.candidates:
                raise ActionError(f"cand: no candidate {cid}")
            return JSONResponse(session.crop(session.state.candidates[cid].centroid, cid))
        try:
            at = [float(v) for v in request.query_params["at"].split(",")]
        except (KeyError, ValueError):
            raise ActionError("at: expected x,y,z") from None
        if len(at) != 3 or not all(abs(v) < 1e8 for v in at):
            raise ActionError("at: expected x,y,z")
        return JSONResponse(session.crop(at))

    async def overview(request: Request) -> Response:
        return JSONResponse(session.overview())

    async def misses(request: Request) -> Response:
        return JSONResponse({"sites": session.misses()})

    async def read_json(request: Request) -> Any:
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            raise _BadBody("expected Content-Type: application/json")
        body = await request.body()
        if len(body) > MAX_BODY_BYTES:
            raise _BadBody(f"a body of {len(body)} bytes, above {MAX_BODY_BYTES}")
        try:
            return json.loads(body)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise _BadBody(f"not JSON ({exc})") from None

    async def action(request: Request) -> Response:
        try:
            body = await read_json(request)
        except _BadBody as exc:
            return refuse(400, str(exc))
        # the journal line is fsynced before the answer; the labels set is written once the user pauses
        summary = session.act(body, save=False)
        session.save_soon()
        return JSONResponse(summary)

    async def save(request: Request) -> Response:
        from mtls.label.export import EXPORT_NAMES

        session.save_now(force=True)
        return JSONResponse({"saved": sorted(EXPORT_NAMES)})

    async def files(request: Request) -> Response:
        session.save_now()  # the set as of the last action, even if the pause that writes it has not come yet
        root = session.out.resolve()
        name = request.path_params["name"]
        target = (root / name).resolve()
        if root not in target.parents or not target.is_file() or Path(name).is_absolute():
            return refuse(404, f"{name}: no such output in the labels folder")
        return FileResponse(target)

    routes = [Route("/", guarded(index)), Route("/api/state", guarded(state)),
              Route("/api/candidate", guarded(candidate)), Route("/api/crop", guarded(crop)),
              Route("/api/overview", guarded(overview)), Route("/api/misses", guarded(misses)),
              Route("/api/action", guarded(action), methods=["POST"]),
              Route("/api/save", guarded(save), methods=["POST"]),
              Route("/files/{name:path}", guarded(files))]
    return Starlette(routes=routes)


class _BadBody(Exception):
    """A request body that is not a JSON document."""


def bind(port: int = 0) -> socket.socket:
    """A listening socket on 127.0.0.1:``port`` (0: a free port)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # no Nagle delay: an answer's head and body are separate writes, and a kept-alive browser connection would
    # otherwise wait for the delayed ACK of the first (about 40 ms an answer); accepted sockets inherit it
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        raise OSError(f"cannot listen on 127.0.0.1:{port} ({exc.strerror}): pick another --port") from None
    sock.listen(64)
    return sock


def serve(session: Session, sock: socket.socket, token: str) -> None:
    """Serve ``session`` on the bound socket until SIGINT or SIGTERM (uvicorn's handling; raised again after)."""
    import uvicorn

    port = sock.getsockname()[1]
    config = uvicorn.Config(make_app(session, token, port), log_level="warning", access_log=False, lifespan="off")
    uvicorn.Server(config).run(sockets=[sock])
