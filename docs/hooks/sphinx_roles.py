"""A Griffe extension: tdcr's docstrings write cross-references as Sphinx roles
(``:class:`~tdcr.envs.reach.ReachEnv```, ``:func:`make_reach```); mkdocstrings reads Markdown.

Each role becomes a Markdown cross-reference (``[`ReachEnv`][tdcr.envs.reach.ReachEnv]``) when
its target is an object that the API pages show (public, in ``tdcr``), looked up as Sphinx
would: the name as written, then relative to the object the docstring belongs to, its class,
its module and its package. Any other target (a test module, another library) becomes code
(`` `KINDS` ``), so a role never leaves a broken link or the role's name in the text. A leading
``~`` shows the last part of the name only, as in Sphinx.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|mod|data|meth|attr|exc|obj|const):`(~?)([^`<>]+?)(\(\))?`")


def _public(path: str) -> bool:
    return all(not part.startswith("_") for part in path.split("."))


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring in the package once it is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        self.package = pkg
        self._rewrite(pkg)

    def _rewrite(self, obj: griffe.Object) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(lambda m: self._replace(m, obj), obj.docstring.value)
        for member in obj.members.values():
            if not member.is_alias:
                self._rewrite(member)

    def _lookup(self, path: str) -> str | None:
        """The canonical path of ``path`` if it names an object of the package, else None."""
        root = self.package.name
        if path != root and not path.startswith(root + "."):
            return None
        try:
            found = self.package if path == root else self.package[path[len(root) + 1 :]]
            canonical = found.canonical_path
        except (KeyError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None
        return canonical if _public(canonical) else None

    def _resolve(self, target: str, obj: griffe.Object) -> str | None:
        target = target.lstrip(".")
        scopes = [obj, *iter_parents(obj)]
        for candidate in [target, *(f"{scope.path}.{target}" for scope in scopes)]:
            found = self._lookup(candidate)
            if found:
                return found
        return None

    def _replace(self, match: re.Match, obj: griffe.Object) -> str:
        short, target, call = match.group(1), match.group(2).strip(), match.group(3) or ""
        text = (target.rsplit(".", 1)[-1] if short else target) + call
        resolved = self._resolve(target, obj)
        return f"[`{text}`][{resolved}]" if resolved else f"`{text}`"


def iter_parents(obj: griffe.Object):
    parent = obj.parent
    while parent is not None:
        yield parent
        parent = parent.parent
