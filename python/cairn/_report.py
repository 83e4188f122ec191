"""Reports of the pipeline's stages: JSON objects read as attributes."""

from __future__ import annotations

import json
from typing import Any


class Report:
    """A stage's report: the fields of its JSON summary as attributes (nested objects as ``Report``\\ s,
    lists as lists), ``to_dict()`` for the plain data and ``str()`` for JSON text."""

    def __init__(self, data: dict[str, Any]):
        self._data = data

    @classmethod
    def from_json(cls, text: str) -> "Report":
        return cls(json.loads(text))

    def __getattr__(self, name: str) -> Any:
        try:
            return _wrap(self._data[name])
        except KeyError:
            raise AttributeError(f"the report has no field {name!r}; it has {', '.join(self._data)}") from None

    def __getitem__(self, name: str) -> Any:
        return _wrap(self._data[name])

    def __contains__(self, name: str) -> bool:
        return name in self._data

    def __dir__(self):
        return list(self._data) + ["to_dict"]

    def to_dict(self) -> dict[str, Any]:
        return self._data

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self._data.items() if not isinstance(v, (dict, list)))
        return f"Report({fields})"

    def __str__(self) -> str:
        return json.dumps(self._data, indent=2)


def _wrap(value: Any) -> Any:
    if isinstance(value, dict):
        return Report(value)
    if isinstance(value, list):
        return [_wrap(v) for v in value]
    return value
