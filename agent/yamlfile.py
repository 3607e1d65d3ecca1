"""Reading a YAML document into a pydantic model, with one clear error per problem.

Plant files and test plans are read the same way: a missing file, a file that is not
YAML, a document that is not a mapping, and the first invalid field each become one
:class:`agent.errors.ConfigError` (of the caller's subclass) naming the source, the
field and the value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from agent.errors import ConfigError

__all__ = ["load_model", "parse_model"]

M = TypeVar("M", bound=BaseModel)


def parse_model(data: Any, model: type[M], error: type[ConfigError], source: str, what: str) -> M:
    """Validate loaded YAML as ``model``.

    Parameters
    ----------
    data
        The loaded document.
    model
        The pydantic model to validate it as.
    error
        The :class:`ConfigError` subclass to raise.
    source
        Where the document came from, for messages.
    what
        What the document is ("a plant file", "a plan"), for messages.
    """
    if not isinstance(data, dict):
        raise error(source, "", type(data).__name__, f"{what} is a YAML mapping")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = err["msg"].removeprefix("Value error, ")
        field = ".".join(str(p) for p in err["loc"])
        raise error(source, field, err.get("input"), msg) from None


def load_model(path: Path | str, model: type[M], error: type[ConfigError], what: str) -> M:
    """Read a YAML file and validate it as ``model`` (see :func:`parse_model`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(str(p), "", str(p), f"cannot read the file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(str(p), "", p.name, f"not valid YAML: {exc}") from None
    return parse_model(data, model, error, str(p), what)
