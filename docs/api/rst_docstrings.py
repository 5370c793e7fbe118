"""Griffe extension for the API pages: flockzoo's RST-flavoured docstrings as Markdown.

The package's docstrings are Google style (``Args:``, ``Returns:``) with three pieces of
reStructuredText in them, which Markdown would print verbatim:

* Sphinx roles, ``:class:`Scenario```, ``:func:`~flockzoo.task.state_grid```, ``:mod:`.sweep```:
  the name is resolved in the docstring's own scope (its module's imports and members, as
  Python would) and becomes a cross-reference to the object's API entry; an object without
  one (a private module, a third-party class) is rendered as plain code. A name that does
  not resolve, or a ``flockzoo.*`` path that does not exist, is a warning, which fails
  ``mkdocs build --strict``: a stale name in a docstring breaks CI the way a broken link in a
  page does.
* simple tables (``=====  =====`` borders): converted to Markdown tables;
* ``Text::`` before a literal block: the block is already indented, which Markdown renders as
  code; only the second colon is dropped.

Loaded by mkdocstrings from ``mkdocs.yml`` (``extensions: [docs/api/rst_docstrings.py]``);
``exclude_docs`` keeps this file out of the site.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import griffe

logger = griffe.get_logger("flockzoo.docs.rst")

_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|obj|exc):`(~?)([\w.]+)`")
_BORDER = re.compile(r"^(\s*)(=+)((?: +=+)+)\s*$")
_LITERAL_INTRO = re.compile(r"(\S)::$", re.MULTILINE)


def _objects(obj: griffe.Object) -> Iterator[griffe.Object]:
    """Every object defined in ``obj`` (itself included), aliases left out."""
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)  # type: ignore[arg-type]


def _module(obj: griffe.Object) -> griffe.Module:
    while not obj.is_module:
        obj = obj.parent  # type: ignore[assignment]
    return obj  # type: ignore[return-value]


def _resolve(obj: griffe.Object, name: str) -> str | None:
    """Full path that ``name`` means inside ``obj``'s docstring, or None."""
    if name.startswith("."):  # relative to the module's package, as in an import
        module = _module(obj)
        package = module if module.is_init_module else module.parent
        return f"{package.path}{name}" if package is not None else None
    head, _, rest = name.partition(".")
    if head == obj.package.name:
        return name
    try:
        base = obj.resolve(head)
    except griffe.NameResolutionError:
        # A dotted name whose head is not in scope is taken as a full path outside the package
        # (``torch.Generator``); a bare name that is not in scope is an error.
        return name if rest else None
    return f"{base}.{rest}" if rest else base


def _exists(collection: griffe.ModulesCollection, path: str, package: str) -> bool:
    """Whether ``path`` names an object of the package (paths outside it are not checked)."""
    if path.split(".", 1)[0] != package:
        return True
    try:
        collection.get_member(path)
    except KeyError:
        return False
    except griffe.AliasResolutionError:
        return True
    return True


def _escape_pipes(cell: str) -> str:
    """Escape ``|`` outside code spans (Markdown tables leave pipes in code spans alone)."""
    parts = re.split(r"(``.*?``|`[^`]*`)", cell)
    return "".join(p if p.startswith("`") else p.replace("|", r"\|") for p in parts)


def _tables(text: str) -> str:
    """Turn RST simple tables into Markdown tables; leave everything else alone."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        match = _BORDER.match(lines[i])
        if not match:
            out.append(lines[i])
            i += 1
            continue
        border = lines[i]
        spans = [(m.start(), m.end()) for m in re.finditer(r"=+", border)]
        starts = [s for s, _ in spans]
        rows: list[list[str]] = []
        header_rows = 0
        j = i + 1
        while j < len(lines) and lines[j].strip():
            if lines[j] == border or _BORDER.match(lines[j]):
                if header_rows == 0 and rows:
                    header_rows = len(rows)
                j += 1
                if j < len(lines) and not lines[j].strip():
                    break
                continue
            cells = [
                lines[j][start : (starts[k + 1] if k + 1 < len(starts) else None)].strip()
                for k, start in enumerate(starts)
            ]
            if rows and (not cells[0] or not any(cells[1:])):  # the row above, continued
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells, strict=True)]
            else:
                rows.append(cells)
            j += 1
        if header_rows == len(rows):  # top and bottom borders only: a table without header
            header_rows = 0
        header = [" ".join(col).strip() for col in zip(*rows[:header_rows], strict=True)]
        header = header or [""] * len(starts)
        indent = match.group(1)

        def row(cells: list[str], indent: str = indent) -> str:
            return indent + "| " + " | ".join(_escape_pipes(c) for c in cells) + " |"

        out.extend(["", row(header), row(["---"] * len(header))])
        out.extend(row(cells) for cells in rows[header_rows:])
        out.append("")
        i = j
    return "\n".join(out)


class RstDocstrings(griffe.Extension):
    """Rewrite every docstring of the package once it is loaded (see the module docstring).

    Args:
        quiet: modules (and their submodules) that have no API page: a name that does not
            resolve in their docstrings is not reported. Private modules (``flockzoo._ray``,
            ``flockzoo.sim._lidar_kernels``) are never reported.
    """

    def __init__(self, quiet: list[str] | None = None) -> None:
        super().__init__()
        self.quiet = tuple(quiet or ())

    def _report(self, obj: griffe.Object, where: str, name: str) -> None:
        private = any(part.startswith("_") for part in _module(obj).path.split("."))
        if private or any(obj.path == q or obj.path.startswith(q + ".") for q in self.quiet):
            logger.debug("%s: cannot resolve %r in %s", where, name, obj.path)
        else:
            logger.warning("%s: cannot resolve %r in %s", where, name, obj.path)

    def on_package(
        self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: object
    ) -> None:
        collection = loader.modules_collection
        for obj in _objects(pkg):
            if obj.docstring is None:
                continue
            where = f"{obj.relative_filepath}:{obj.docstring.lineno}"

            def role(match: re.Match[str], obj: griffe.Object = obj, where: str = where) -> str:
                short, name = match.groups()
                title = name.rsplit(".", 1)[-1] if short else name
                target = _resolve(obj, name)
                if target is not None and not _exists(collection, target, pkg.name):
                    # ``benchmarl.experiment.Experiment`` inside flockzoo.integrations, whose
                    # submodule ``benchmarl`` shadows the name: read it as an absolute path
                    # outside the package, as Sphinx does.
                    dotted_outside = "." in name and not name.startswith((".", pkg.name + "."))
                    target = name if dotted_outside else None
                if target is None:
                    self._report(obj, where, name)
                    return f"`{title}`"
                return f'<autoref identifier="{target}" optional><code>{title}</code></autoref>'

            value = _tables(obj.docstring.value)
            value = _LITERAL_INTRO.sub(r"\1:", value)
            obj.docstring.value = _ROLE.sub(role, value)
