"""What the API does with a bad value: one 422 sentence naming the field, the value and
why, an audit row for the attempt, and never a 500.

Refused before anything reads it: a JSON body with ``NaN``, ``Infinity`` or a number too
large for a float (Python's ``json`` accepts all three), a NUL byte or a lone surrogate
in any string of the path, the query, a JSON body or a form (PostgreSQL cannot keep
either), and an id outside 1 … 2⁶³−1 (:data:`Id`: SQLite overflows past it). Every
validation error is answered as one sentence (:func:`sentence`), the full list beside it
without the offending input (which may not be JSON at all). Text that goes into an
audit row is made to fit its column (:func:`cell`), so the row of a hostile attempt is
kept rather than lost.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Coroutine, Iterable, Sequence
from typing import Annotated, Any

from fastapi import HTTPException, Path, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.datastructures import UploadFile

from agent.service.windows import INT64_MAX

__all__ = [
    "INT64_MAX",
    "Id",
    "RefusedInput",
    "StrictRoute",
    "cell",
    "first_error",
    "refused_input",
    "sentence",
    "validation_failed",
]

Id = Annotated[int, Path(ge=1, le=INT64_MAX, description="a row's id, 1 … 2⁶³−1")]
_SHOWN = 60  # characters of a refused value shown in the answer


class RefusedInput(HTTPException):
    """A value the API refuses before any route reads it (422, one sentence)."""

    def __init__(self, detail: str) -> None:
        super().__init__(status.HTTP_422_UNPROCESSABLE_CONTENT, detail)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def _text_problem(text: str) -> str | None:
    """Why a string cannot be kept (a NUL byte, a lone surrogate), or ``None``."""
    if "\x00" in text:
        return "holds a NUL byte (\\u0000), which no field may hold"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return "holds a lone surrogate, which is not text"
    return None


def _check_texts(items: Iterable[tuple[str, Any]]) -> None:
    """Refuse the first string (a key or a value, at any depth) that cannot be kept."""
    stack = list(items)
    while stack:
        where, value = stack.pop()
        if isinstance(value, str):
            problem = _text_problem(value)
            if problem is not None:
                raise RefusedInput(f"{where} = {_shown(value)} {problem}")
        elif isinstance(value, dict):
            for k, v in value.items():
                problem = _text_problem(k)
                if problem is not None:
                    raise RefusedInput(f"a key of {where} {problem}")
                stack.append((f"{where}.{k}", v))
        elif isinstance(value, list):
            stack.extend((f"{where}.{i}", v) for i, v in enumerate(value))


def _no_constant(name: str) -> Any:
    raise RefusedInput(f"the body holds {name}: JSON numbers must be finite")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise RefusedInput(f"the body holds {_shown(text)}: too large for a number")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:  # more digits than Python reads (4300)
        raise RefusedInput(f"the body holds an integer of {len(text)} digits") from None


class _StrictRequest(Request):
    """A request whose JSON body has finite numbers and keepable strings only."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                parsed = json.loads(
                    body, parse_constant=_no_constant, parse_float=_finite, parse_int=_integer
                )
            except UnicodeDecodeError:
                raise RefusedInput("the body is not UTF-8 text") from None
            _check_texts([("body", parsed)])
            self._json = parsed
        return self._json


class StrictRoute(APIRoute):
    """The API's routes: the path, the query, a form and a JSON body checked (NUL bytes,
    lone surrogates, non-finite numbers) before the route or its dependencies run."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict(request: Request) -> Response:
            checked = _StrictRequest(request.scope, request.receive)
            _check_texts([("the path", checked.url.path)])
            _check_texts((f"query {k}", v) for k, v in checked.query_params.multi_items())
            kind = checked.headers.get("content-type", "")
            if kind.startswith(("application/x-www-form-urlencoded", "multipart/form-data")):
                form = await checked.form()  # kept by the request: the route reads it again
                _check_texts(
                    (f"form {k}", v) for k, v in form.multi_items() if not isinstance(v, UploadFile)
                )
            return await handler(checked)

        return strict


def _where(loc: Sequence[Any]) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    return ".".join(parts) or "the body"


def first_error(errors: Sequence[Any]) -> tuple[str, Any, str]:
    """The first of pydantic's validation errors as ``(field, value, why)``: the value is
    ``...`` when there is none to show (missing, or a whole object), ``why`` says how
    many more errors there are."""
    if not errors:
        return "the request", ..., "not valid"
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    if first.get("type") == "json_invalid":
        why = (first.get("ctx") or {}).get("error", "not JSON")
        at = first.get("loc", ("", "?"))[-1]
        return "the body", ..., f"not JSON: {why} at character {at}"
    msg = str(first.get("msg", "not valid")).removeprefix("Value error, ")
    value = first.get("input", ...)
    if not isinstance(value, str | int | float | bool) or first.get("type") == "missing":
        value = ...
    return _where(first.get("loc", ())), value, msg + more


def sentence(errors: Sequence[Any]) -> str:
    """Pydantic's validation errors as one sentence: the first one's field, value and
    why, and how many more there are."""
    where, value, why = first_error(errors)
    shown = "" if value is ... else f" = {_shown(value)}"
    return f"{where}{shown}: {why}"


def _plain(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """The errors without their input (it may be NaN, bytes, anything)."""
    return [
        {
            "loc": [p if isinstance(p, int | str) else str(p) for p in e.get("loc", ())],
            "msg": str(e.get("msg", "")),
            "type": str(e.get("type", "")),
        }
        for e in errors
    ]


def _refused(request: Request, detail: str) -> None:
    """Tell the audit middleware this request was refused as bad input, and why."""
    request.state.refused = detail


async def validation_failed(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's validation error as one sentence (422), its list of errors beside it."""
    assert isinstance(exc, RequestValidationError)  # registered for it alone
    errors = list(exc.errors())
    detail = sentence(errors)
    _refused(request, detail)
    return JSONResponse({"detail": detail, "errors": _plain(errors)}, status_code=422)


async def refused_input(request: Request, exc: Exception) -> JSONResponse:
    """A value refused before the route (422, one sentence)."""
    assert isinstance(exc, RefusedInput)  # registered for it alone
    detail = str(exc.detail)
    _refused(request, detail)
    return JSONResponse({"detail": detail}, status_code=exc.status_code)


def cell(text: str, size: int) -> str:
    """``text`` made to fit an audit column of ``size`` characters: control characters
    shown as escapes (a NUL cannot be kept by PostgreSQL), cut with an ellipsis."""
    safe = "".join(
        c if c.isprintable() and _text_problem(c) is None else c.encode("unicode_escape").decode()
        for c in text
    )
    return safe if len(safe) <= size else safe[: size - 1] + "…"
