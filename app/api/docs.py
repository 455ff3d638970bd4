"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) with their assets served by this server.

The JavaScript and CSS come from the ``fastapi-offline`` package (MIT; it ships Swagger UI,
Apache-2.0, and ReDoc, MIT, unchanged: see its ``static/`` folder and the LICENSE notes in
``docs/api.md``), so the pages work on a hospital network without internet access and under
the docs CSP of :mod:`app.core.headers` (no inline scripts, nothing from another origin).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

#: Where the packaged assets are mounted (``app.core.headers.DOCS_PREFIXES`` covers it).
STATIC_URL = "/static-docs"
_VENDOR = Path(str(files("fastapi_offline") / "static"))
_OWN = Path(__file__).resolve().parents[1] / "static"

_SWAGGER = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>{title}: REST API (Swagger UI)</title>
<link rel="icon" href="{static}/vendor/favicon.png">
<link rel="stylesheet" href="{static}/vendor/swagger-ui.css"></head>
<body><div id="swagger-ui"></div>
<script src="{static}/vendor/swagger-ui-bundle.js"></script>
<script src="{static}/swagger-init.js" data-openapi-url="{openapi}"></script>
</body></html>"""

_REDOC = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>{title}: REST API (ReDoc)</title>
<link rel="icon" href="{static}/vendor/favicon.png"></head>
<body><redoc spec-url="{openapi}"></redoc>
<script src="{static}/vendor/redoc.standalone.js"></script>
</body></html>"""


def install_docs(app: FastAPI) -> None:
    """Add ``/docs``, ``/redoc`` and the assets to an app created with ``docs_url=None,
    redoc_url=None``."""
    openapi = app.openapi_url or "/openapi.json"
    values = {"title": app.title, "static": STATIC_URL, "openapi": openapi}
    app.mount(f"{STATIC_URL}/vendor", StaticFiles(directory=_VENDOR), name="docs-vendor")
    app.mount(STATIC_URL, StaticFiles(directory=_OWN), name="docs-static")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return HTMLResponse(_SWAGGER.format(**values))

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return HTMLResponse(_REDOC.format(**values))
