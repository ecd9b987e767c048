"""The reference of experiment and transform files, rendered as Markdown from ``testbed.config.schema``.

``markdown()`` returns it; ``python -m testbed.config.reference [PATH]`` writes it to ``docs/experiments.md``
(or PATH; ``--help`` prints the usage, an output path that looks like an option is refused).
``tests/test_config_schema.py`` checks that the shipped ``docs/experiments.md`` is this text.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

from testbed.config import schema

DOC_PATH = Path("docs") / "experiments.md"
"""Where the reference lives, relative to the repository root."""

_HEADER = """\
# Experiment and transform files

<!-- Generated from testbed/config/schema.py by `python -m testbed.config.reference`: edit the schema, not this
file (tests/test_config_schema.py checks that the two agree). -->

Every key of every table: its type, unit, range, default and meaning, as the loader checks them
(`testbed.config.schema`). Units are SI. A wrong key or value is refused before anything runs, with one line
naming the file, the key, the value and why (`FILE: key = value: reason`, exit code 2 from the command line).

## In an editor

`testbed schema --json` prints the JSON Schema (draft 2020-12) of experiment files, generated from the same
schema as this page (`--kind transform`: of transform files): every key with its type, unit (in its description),
range, choices and default, and no key that the loader would refuse as unknown. An editor that checks TOML against
a JSON Schema (taplo, and Even Better TOML in VS Code, which runs taplo) then underlines a wrong key or value and
completes the keys as you type. Write the schemas once, beside your files:

<!-- doc-test: run -->
```sh
testbed schema --json > experiment.schema.json
testbed schema --json --kind transform > transform.schema.json
```

and point the editor at them, either with a directive on the first line of a file:

```toml
#:schema ./experiment.schema.json
name = "my_experiment"
```

or for a whole folder, in a `.taplo.toml` (or `taplo.toml`) at the root of the workspace (when rules overlap,
the last one applies; a controller design file, `tp_design*.toml`, is neither kind):

```toml
[[rule]]
include = ["experiments/*.toml"]
exclude = ["experiments/tp_design*.toml"]
[rule.schema]
path = "./experiment.schema.json"

[[rule]]
include = ["experiments/*_transform.toml"]
[rule.schema]
path = "./transform.schema.json"
```

The JSON Schema says what one key or one table may hold; the rules between keys, the checks across tables and
the limits below stay the loader's (`testbed run --plan FILE` checks a file without running it).
"""


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, float):
        return f"`{value:g}`"
    if isinstance(value, dict):
        return "`{" + ", ".join(f"{k} = {_value(v).strip('`')}" for k, v in value.items()) + "}`"
    return f"`{value}`"


def _type(key: schema.Key) -> str:
    words = schema.TYPES[key.type]
    if key.choices and key.type == "str":
        return " | ".join(f'`"{c}"`' for c in key.choices) + (f" or {key.or_doc}" if key.or_pattern else "")
    if key.choices:
        return f"{words} or " + " | ".join(f'`"{c}"`' for c in key.choices)
    return words


def _default(key: schema.Key) -> str:
    if key.default is schema.REQUIRED:
        return "required"
    if key.default is None:
        return key.default_doc or "not set"
    return _value(key.default)


def _range(key: schema.Key) -> str:
    if key.type in ("str", "name") and key.hi is not None:
        return f"at most {key.hi:g} characters"
    if key.type == "seed":
        return "0 to 2^63 - 1"
    return key.range_text() or "-"


def _rule(reason: str) -> str:
    return re.sub(r"\{(\w+)(?:!r)?\}", r"`\1`", reason)


def _table(spec: schema.Table) -> list[str]:
    lines = []
    if spec.keys:
        lines += ["| key | type | unit | range | default | meaning |", "|---|---|---|---|---|---|"]
        for key in spec.keys:
            default = ("derived from the top-level `seed`" if spec.seeded is not None and key.name == "seed"
                       else _default(key))
            lines.append("| " + " | ".join(_cell(c) for c in (f"`{key.name}`", _type(key), key.unit or "-",
                                                              _range(key), default, key.doc))
                         + " |")
    notes = []
    if spec.seeded is not None:
        notes.append(f"Random: needs a `seed` ({spec.seeded_doc}): its own, or one derived from the top-level "
                     "`seed`.")
    notes += [f"Rule: `{rule.key}`: {_rule(rule.reason)}." for rule in spec.rules]
    if notes:
        lines += ["", *notes]
    return lines


def _section(spec: schema.Table | schema.Kinded) -> list[str]:
    title = f"`[{spec.name}]`" + (" (required)" if spec.required else "")
    lines = [f"### {title}", "", spec.doc, ""]
    if isinstance(spec, schema.Kinded):
        kinds = ", ".join(f"`{k}`" for k in spec.names())
        lines += [f"`kind` (required): one of {kinds}." if spec.default is None
                  else f"`kind`: one of {kinds}; without it `{spec.default}`.", ""]
        for kind in spec.kinds:
            lines += [f"#### `kind = \"{kind.kind}\"`", "", kind.doc, "", *_table(kind), ""]
        return lines
    return [*lines, *_table(spec), ""]


def _file(spec: schema.FileSchema) -> list[str]:
    lines = [f"## {spec.name.capitalize()} files", "", spec.doc, "", "### Top-level keys", "", *_table(spec.top), ""]
    for table in spec.tables:
        lines += _section(table)
    if spec.checks:
        lines += ["### Checks across tables", ""] + [f"- {check}" for check in spec.checks] + [""]
    if spec.limits:
        lines += ["### Limits", "", "| limit | value | unit | why |", "|---|---|---|---|"]
        lines += [f"| {_cell(lim.name)} | {lim.value:,.0f} | {lim.unit} | {_cell(lim.doc)} |" for lim in spec.limits]
        lines.append("")
    return lines


def _scales() -> list[str]:
    lines = ["## Scales of the units", "", "Every number key's range lies within its unit's scale (`schema.SCALES`): "
             "at most `largest` in magnitude, and a nonzero value at least `smallest` (0 stays allowed where the "
             "key allows it). The ranges above include them.", "",
             "| unit | largest | why | smallest nonzero | why |", "|---|---|---|---|---|"]
    lines += [f"| {scale.unit or '(none)'} | {scale.largest:g} | {_cell(scale.large)} | {scale.smallest:g} | "
              f"{_cell(scale.small)} |"
              for scale in schema.SCALES.values()]
    return [*lines, ""]


def markdown(files: tuple[schema.FileSchema, ...] = schema.FILES) -> str:
    """The reference of ``files`` (default: experiment and transform files) as one Markdown document, with the
    scales of the units."""
    lines = [_HEADER]
    for spec in files:
        lines += _file(spec)
    lines += _scales()
    return "\n".join(lines).rstrip() + "\n"


def write(path: str | Path = DOC_PATH) -> Path:
    """Write the reference to ``path`` (atomically); returns the path."""
    from testbed.store.provenance import write_atomic

    return write_atomic(Path(path), markdown().encode())


USAGE = f"""\
usage: python -m testbed.config.reference [PATH]

Write the reference of experiment and transform files (rendered from testbed/config/schema.py) to PATH
(default {DOC_PATH}), atomically, and print the path written. Run it from the repository's root.
"""


def main(argv: list[str]) -> int:
    """``python -m testbed.config.reference [PATH]``: 0 written (or ``-h`` / ``--help`` answered), 2 refused (one
    line on stderr): more than one argument, or a PATH that starts with ``-`` (an option this command does not
    take, never a file name to write; ``./-name`` writes such a file)."""
    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return 0
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        what = "one PATH at most" if len(argv) > 1 else f"{argv[0]!r} looks like an option, not a PATH"
        print(f"python -m testbed.config.reference: error: {what} (usage: python -m testbed.config.reference "
              "[PATH]; a file whose name starts with '-' is written as ./NAME)", file=sys.stderr)
        return 2
    print(write(argv[0] if argv else DOC_PATH))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
