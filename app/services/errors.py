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

    def __reduce__(self) -> tuple[object, ...]:
        # Picklable with its problems (it crosses the process boundary of app.services.workers).
        return (_rebuild, (type(self), self.message, self.problems, self.headers))


def _rebuild(
    cls: type[ServiceError], message: str, problems: list[DataProblem], headers: dict[str, str]
) -> ServiceError:
    return cls(message, problems=problems, headers=headers)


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


class TooManyRequests(ServiceError):
    """429; always carries ``Retry-After``."""

    status_code = 429
    code = "too_many_requests"
