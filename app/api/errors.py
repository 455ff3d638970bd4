"""One error model for every 4xx/5xx: ``{"error": {"code", "message", "problems"}}``."""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.schemas import ErrorBody
from app.services.errors import ServiceError
from kneebrace.errors import DataProblem

log = logging.getLogger("kneebrace.app")

#: Documented on every API operation so that the OpenAPI schema states the error shape.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorBody, "description": HTTPStatus(status).phrase}
    for status in (400, 401, 403, 404, 409, 412, 413, 415, 422, 428, 429, 500, 503)
}


#: Codes that must not follow the Python version's status phrase (413 is "Request Entity Too
#: Large" in 3.11 and "Content Too Large" in 3.13; the service layer says payload_too_large).
_STABLE_CODES = {413: "payload_too_large", 422: "invalid_request"}


def status_code_name(status: int) -> str:
    """The ``error.code`` of a bare HTTP status, e.g. 404 -> "not_found"."""
    if status in _STABLE_CODES:
        return _STABLE_CODES[status]
    try:
        return HTTPStatus(status).phrase.lower().replace(" ", "_").replace("-", "_")
    except ValueError:
        return "error"


def error_body(
    code: str, message: str, problems: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """The one error model ``{"error": {"code", "message", "problems"}}``."""
    return {"error": {"code": code, "message": message, "problems": problems or []}}


def error_response(
    status: int,
    message: str,
    *,
    code: str | None = None,
    problems: list[dict[str, Any]] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    body = error_body(code or status_code_name(status), message, problems)
    return JSONResponse(body, status_code=status, headers=headers)


def _validation_problems(exc: RequestValidationError) -> list[dict[str, Any]]:
    problems = []
    for err in exc.errors():
        loc = [str(p) for p in err.get("loc", ())]
        problems.append(
            DataProblem(
                reason=str(err.get("msg", "invalid")), column=".".join(loc) or None
            ).as_dict()
        )
    return problems


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def _service(_request: Request, exc: ServiceError) -> JSONResponse:
        return error_response(
            exc.status_code,
            exc.message,
            code=exc.code,
            problems=[p.as_dict() for p in exc.problems],
            headers=exc.headers,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return error_response(
            exc.status_code, str(exc.detail), headers=dict(exc.headers or {}) or None
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(
            422,
            "the request is invalid",
            code="invalid_request",
            problems=_validation_problems(exc),
        )

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return error_response(500, "internal server error", code="internal_error")
