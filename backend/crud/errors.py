"""Domain errors raised by crud; ``backend.main`` maps them to HTTP, the CLI to one sentence."""

from __future__ import annotations


class NotFound(Exception):
    """No ``entity`` with this id (HTTP 404)."""

    def __init__(self, entity: str, entity_id: int) -> None:
        super().__init__(f"{entity} {entity_id}: not found")


class Conflict(Exception):
    """A value clashes with an existing row (HTTP 409); the message starts with the field's name."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


class Invalid(Exception):
    """A value that cannot be used (HTTP 422, in the shape of FastAPI's validation errors); the message
    starts with the field's name."""

    def __init__(self, field: str, message: str, source: str = "body") -> None:
        self.field = field
        self.source = source
        super().__init__(message if message.startswith(field) else f"{field}: {message}")


class TooLarge(Exception):
    """An upload above the cap (HTTP 413); the message starts with the field's name."""

    def __init__(self, field: str, limit_bytes: int) -> None:
        self.field = field
        super().__init__(f"{field}: larger than {limit_bytes // (1024 * 1024)} MB")
