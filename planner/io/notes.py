"""Reader warnings, counted per kind so that a city with a thousand gaps gives one line, not a thousand."""

from __future__ import annotations

_MAX_EXAMPLES = 3


class Notes:
    """Collects warnings; ``add`` the same template again and it is counted, not repeated.

    A template may use ``{n}`` (the count), ``{s}`` (plural ending), ``{have}`` and ``{were}``,
    e.g. ``"{n} building{s} {have} no height in the data; 10 m assumed"``.
    """

    def __init__(self) -> None:
        self._seen: dict[str, list[str]] = {}

    def add(self, template: str, example: str = "") -> None:
        examples = self._seen.setdefault(template, [])
        examples.append(example)

    def lines(self) -> tuple[str, ...]:
        out = []
        for template, examples in self._seen.items():
            n = len(examples)
            line = template.format(n=n, s="" if n == 1 else "s", have="has" if n == 1 else "have",
                                   were="was" if n == 1 else "were")
            named = [e for e in examples if e][:_MAX_EXAMPLES]
            if named:
                more = ", ..." if n > len(named) else ""
                line += f" ({', '.join(named)}{more})"
            out.append(line)
        return tuple(out)
