"""Errors of the service layer; the API turns each into ``{"error": {...}}`` with its status."""

from __future__ import annotations

from collections.abc import Sequence

from kneebrace.errors import DataProblem


class ServiceError(Exception):
    status_code = 400
    code = "bad_request"

    def __init__(
        self,
        message: str,
        *,
        problems: Sequence[DataProblem] = (),
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.problems = list(problems)
        self.headers = headers or {}


class NotFound(ServiceError):
    status_code = 404
    code = "not_found"


class Forbidden(ServiceError):
    status_code = 403
    code = "forbidden"


class Conflict(ServiceError):
    status_code = 409
    code = "conflict"


class PreconditionFailed(ServiceError):
    status_code = 412
    code = "precondition_failed"


class PreconditionRequired(ServiceError):
    status_code = 428
    code = "precondition_required"


class PayloadTooLarge(ServiceError):
    status_code = 413
    code = "payload_too_large"


class InvalidData(ServiceError):
    status_code = 422
    code = "invalid_data"


class Unavailable(ServiceError):
    status_code = 503
    code = "unavailable"


class UnsupportedMedia(ServiceError):
    status_code = 415
    code = "unsupported_media_type"
