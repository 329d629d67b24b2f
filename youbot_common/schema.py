"""Declarative config schemas: one table of keys per TOML section, checked in one place.

Every config reader of the project (driver, MoCap, real-time, agent, coordinator, scenario)
describes its sections as :class:`Section` objects: each :class:`Key` has a kind, a unit, a
default and an allowed range. :meth:`Section.check` validates a parsed TOML table against it
and *collects* every problem (wrong type, NaN, inf, out of range, unknown or missing key) in
a :class:`Problems` list instead of stopping at the first; :meth:`Problems.raise_if_any`
then raises one :class:`ConfigProblems` that lists them all, each naming the file, the
section, the key, the value and the allowed range. The reference tables in
docs/config-reference.md are generated from the same objects (:meth:`Section.markdown`), so
the documented ranges are the enforced ones.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from youbot_hil.common.errors import ConfigError

KINDS = ("int", "float", "bool", "str", "choice", "floats", "ints", "address", "ipv4")


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""Default of a key that must be given."""
NO_DEFAULT: Any = None
"""Default of an optional key without a value (the reader decides)."""


class ConfigProblems(ConfigError):
    """Every problem found in one config file.

    Attributes:
        source: the file (or other source) the problems are in.
        problems: one line per problem, each naming section, key, value and what is valid.
    """

    def __init__(self, source: str, problems: Iterable[str]) -> None:
        self.source = source
        self.problems = tuple(problems)
        if len(self.problems) == 1:
            text = f"{source}: {self.problems[0]}"
        else:
            lines = "".join(f"\n  - {p}" for p in self.problems)
            text = f"{source}: {len(self.problems)} problems:{lines}"
        super().__init__(text)


class Problems:
    """Collects the problems of one config file (see the module docstring)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.items: list[str] = []

    def add(self, problem: str) -> None:
        """Record one problem (a line that names section, key, value and the valid range)."""
        self.items.append(problem)

    def take(self, exc: ConfigError) -> None:
        """Record the problems of a ConfigError raised by a constructor's own checks."""
        if isinstance(exc, ConfigProblems):
            self.items.extend(exc.problems)
        else:
            self.items.append(str(exc))

    def __bool__(self) -> bool:
        return bool(self.items)

    def raise_if_any(self) -> None:
        """Raise :class:`ConfigProblems` with every recorded problem, if there is one."""
        if self.items:
            raise ConfigProblems(self.source, self.items)


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Key:
    """One key of a section.

    Attributes:
        name: the TOML key.
        kind: one of :data:`KINDS`: ``int``, ``float`` (finite), ``bool``, ``str``,
            ``choice`` (a string of ``choices``), ``floats`` / ``ints`` (a list, each entry
            in the range; ``length`` entries, or up to ``max_length``), ``address``
            (``"HOST:PORT"``), ``ipv4``.
        unit: SI unit of the value (``"s"``, ``"m"``, ``"Hz"``), or "".
        default: the value when the key is absent, :data:`REQUIRED`, or None (optional).
        lo / hi: the allowed closed range (None: unbounded on that side; numbers, and the
            entries of ``floats`` / ``ints``; the port of an ``address``).
        lo_open: the lower bound itself is excluded (``(lo, hi]``).
        choices: the allowed strings of a ``choice``.
        length / max_length: exact / largest number of entries of a list.
        doc: one line for the reference table.
        safety: the key bounds a safety budget (timeouts, speeds, gains, rates).
    """

    name: str
    kind: str
    default: Any = NO_DEFAULT
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None
    max_length: int | None = None
    doc: str = ""
    safety: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"schema key {self.name}: kind {self.kind!r} not in {KINDS}")

    @property
    def required(self) -> bool:
        """True when the key must be given."""
        return self.default is REQUIRED

    def range_text(self) -> str:
        """The allowed values in words, e.g. ``10 .. 1000 Hz`` or ``"can" | "ethercat"``."""
        if self.kind == "choice":
            return " \\| ".join(f'"{c}"' for c in self.choices)
        if self.kind == "bool":
            return "true \\| false"
        if self.kind in ("str", "ipv4"):
            return "IPv4 address" if self.kind == "ipv4" else "text"
        if self.kind == "address":
            lo_port = 0 if self.lo is None else self.lo
            hi_port = 65535 if self.hi is None else self.hi
            return f'"HOST:PORT", port in [{_fmt(lo_port)}, {_fmt(hi_port)}]'
        if self.lo is None and self.hi is None:
            bounds = "finite" if self.kind in ("float", "floats") else "any"
        else:
            lo = "-inf" if self.lo is None else _fmt(self.lo)
            hi = "inf" if self.hi is None else _fmt(self.hi)
            left = "(" if self.lo_open else "["
            bounds = f"{left}{lo}, {hi}]"
        unit = f" {self.unit}" if self.unit else ""
        if self.kind in ("floats", "ints"):
            n = f"{self.length} " if self.length else ""
            most = f", at most {self.max_length}" if self.max_length else ""
            return f"{n}entries{most}, each in {bounds}{unit}"
        return f"{bounds}{unit}"

    def check(self, value: Any) -> tuple[Any, str | None]:
        """``(coerced value, None)`` or ``(None, what is wrong)``."""
        try:
            return self._coerce(value), None
        except _Bad as bad:
            return None, f"{self.name} = {_show(value)}: {bad}"

    def _coerce(self, value: Any) -> Any:
        kind = self.kind
        if kind == "bool":
            if not isinstance(value, bool):
                raise _Bad("expected true or false")
            return value
        if kind == "choice":
            if value not in self.choices:
                raise _Bad(f"expected one of {self.range_text()}".replace("\\|", "|"))
            return value
        if kind == "str":
            if not isinstance(value, str) or not value:
                raise _Bad("expected a non-empty string")
            return value
        if kind == "ipv4":
            return _ipv4(value)
        if kind == "address":
            return self._address(value)
        if kind in ("floats", "ints"):
            return self._list(value)
        return self._number(value, kind)

    def _number(self, value: Any, kind: str) -> float | int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Bad(f"expected {'an integer' if kind in ('int', 'ints') else 'a number'}")
        if kind in ("int", "ints") and not isinstance(value, int):
            raise _Bad("expected an integer")
        if not math.isfinite(value):
            raise _Bad(f"not a finite number; allowed {self.range_text()}")
        lo_bad = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        if lo_bad or (self.hi is not None and value > self.hi):
            raise _Bad(f"outside the allowed range {self.range_text()}")
        return float(value) if kind in ("float", "floats") else int(value)

    def _list(self, value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise _Bad(f"expected a list ({self.range_text()})")
        if self.length is not None and len(value) != self.length:
            raise _Bad(f"expected {self.length} entries, got {len(value)}")
        if self.max_length is not None and len(value) > self.max_length:
            raise _Bad(f"at most {self.max_length} entries, got {len(value)}")
        return tuple(self._number(v, self.kind) for v in value)

    def _address(self, value: Any) -> str:
        if not isinstance(value, str) or ":" not in value:
            raise _Bad('expected "HOST:PORT"')
        host, _, port = value.rpartition(":")
        if not host or not port.isdigit():
            raise _Bad('expected "HOST:PORT" with a numeric port')
        lo = 0 if self.lo is None else self.lo
        hi = 65535 if self.hi is None else self.hi
        if not lo <= int(port) <= hi:
            raise _Bad(f"port outside {_fmt(lo)}..{_fmt(hi)}")
        return value


class _Bad(Exception):
    """Internal: why one value is refused."""


def _show(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _ipv4(value: Any) -> str:
    if not isinstance(value, str):
        raise _Bad("expected an IPv4 address string")
    try:
        ipaddress.IPv4Address(value)
    except ValueError:
        raise _Bad("not an IPv4 address") from None
    return value


@dataclass(frozen=True)
class Section:
    """One TOML table (``[name]``) or array of tables (``[[name]]``, ``array=True``).

    Attributes:
        name: the dotted TOML name (``"agent"``, ``"mocap.transform"``).
        keys: its keys.
        array: an array of tables.
        doc: one line for the reference.
        subtables: names of nested tables or arrays allowed in it (checked by their own
            Section), so they are not unknown keys.
    """

    name: str
    keys: tuple[Key, ...]
    array: bool = False
    doc: str = ""
    subtables: tuple[str, ...] = ()

    @property
    def title(self) -> str:
        """``[name]`` or ``[[name]]``."""
        return f"[[{self.name}]]" if self.array else f"[{self.name}]"

    def key(self, name: str) -> Key:
        """The key called ``name``."""
        for k in self.keys:
            if k.name == name:
                return k
        raise KeyError(name)

    def names(self) -> set[str]:
        """Every key name of the section."""
        return {k.name for k in self.keys}

    def defaults(self) -> dict[str, Any]:
        """The keys with a default value, and that value."""
        return {k.name: k.default for k in self.keys if k.default not in (REQUIRED, None)}

    def check(
        self, table: Any, problems: Problems, where: str | None = None
    ) -> dict[str, Any] | None:
        """Validate one table; every problem goes to ``problems``.

        Returns the coerced values of the keys given and valid (absent keys are left to
        the reader's defaults), or None when ``table`` is not a table at all.
        """
        where = where or self.title
        if not isinstance(table, Mapping):
            problems.add(f"{where} must be a table, got {_show(table)}")
            return None
        valid = self.names()
        for name in sorted(set(table) - valid - set(self.subtables)):
            allowed = ", ".join(sorted(valid | set(self.subtables)))
            problems.add(f"{where} unknown key {name!r} (valid: {allowed})")
        out: dict[str, Any] = {}
        for key in self.keys:
            if key.name not in table:
                if key.required:
                    problems.add(f"{where} {key.name} is required ({key.range_text()})")
                continue
            value, error = key.check(table[key.name])
            if error is not None:
                problems.add(f"{where} {error}".replace("\\|", "|"))
            else:
                out[key.name] = value
        return out

    def check_array(self, value: Any, problems: Problems) -> list[dict[str, Any]]:
        """Validate an array of tables (absent: empty); the valid entries' values."""
        if value is None:
            return []
        if not isinstance(value, list):
            problems.add(f"{self.title} must be an array of tables, got {_show(value)}")
            return []
        out = []
        for i, item in enumerate(value):
            checked = self.check(item, problems, f"{self.title} #{i + 1}")
            if checked is not None:
                out.append(checked)
        return out

    def markdown(self) -> str:
        """The reference table of this section (docs/config-reference.md)."""
        lines = [
            f"#### `{self.title}`" + (f": {self.doc}" if self.doc else ""),
            "",
            "| key | type | unit | default | allowed | meaning |",
            "|---|---|---|---|---|---|",
        ]
        for k in self.keys:
            if k.required:
                default = "**required**"
            elif k.default is None:
                default = "(none)"
            else:
                default = f"`{_toml(k.default)}`"
            safety = " **(safety)**" if k.safety else ""
            lines.append(
                f"| `{k.name}` | {k.kind} | {k.unit or '-'} | {default} | {k.range_text()} "
                f"| {k.doc.replace('|', chr(92) + '|')}{safety} |"
            )
        return "\n".join(lines)


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return _fmt(value)


def check_sections(
    doc: Any, sections: Mapping[str, Section | None], problems: Problems
) -> dict[str, Any]:
    """Top-level check: ``doc`` must be a table whose entries are the ``sections`` names
    (a None value: checked by the caller); returns each present entry (unchecked)."""
    if not isinstance(doc, Mapping):
        problems.add(f"expected a TOML document, got {_show(doc)}")
        return {}
    for name in sorted(set(doc) - set(sections)):
        problems.add(f"unknown section [{name}] (valid: {', '.join(sorted(sections))})")
    return {name: doc[name] for name in sections if name in doc}
