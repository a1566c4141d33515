"""The files a stage uses, and the guard that keeps every command from writing over them.

Before it writes anything, every command that writes -- ``bake`` (its layer,
captures folder, journal and lock), ``validate --fix`` (the fix layer) and
``--report`` (the report's files), ``preview`` (the PNG and its legend),
``export`` (the bundle's files) -- calls :func:`check_outputs` with what it
is about to write.  An output that is a file the stage uses, or a folder
that holds one, stops the command with :class:`StageFileConflict`: one line
naming the output, the layer and the attribute (or composition arc) that
uses it, and :data:`OVERWRITE_FLAG`, the option that allows it (``bake``
and ``--fix`` never write over one of the stage's *layers*, flag or not:
their new layer sublayers the stage).

The files a stage uses (:func:`used_files`): the layers it composes
(``Usd.Stage.GetUsedLayers``) and everything ``UsdUtils.ComputeAllDependencies``
finds from its root layer, under the stage's resolver context -- every layer
of every arc (sublayers, references, payloads, in every variant), and every
asset path authored in them (textures, captures, split-sum chains, MaterialX
documents, value clips, UDIM tiles), resolved; plus the asset paths that do
not resolve yet, anchored, since a file written there would change what the
stage reads.  A file inside a USDZ package counts as the package file.
Paths are compared by their real path and, for files that exist, by device
and inode (hard links, other spellings).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache

#: The option, shared by every command, that lets an output replace a file the stage uses.
OVERWRITE_FLAG = "--overwrite-stage-files"
OVERWRITE_HELP = ("write outputs even where they replace a file the stage uses (a layer, texture, capture, "
                  "MaterialX document...); without it such an output stops the command with exit 2, nothing written")


class StageFileConflict(ValueError):
    """An output would replace a file the stage uses; the message names both and the flag."""


@dataclass
class UsedFiles:
    """What :func:`used_files` found: real paths, the identities of those that exist, and who names them."""

    root: str
    paths: set[str] = field(default_factory=set)
    #: the real paths of the stage's layers (a subset of ``paths``)
    layers: set[str] = field(default_factory=set)
    #: ``(st_dev, st_ino) -> real path`` of the files that exist
    inodes: dict[tuple[int, int], str] = field(default_factory=dict)
    #: ``(layer, asset path as authored)`` of every dependency, to say who uses a file
    named: list = field(default_factory=list)

    def add(self, path: str, layer: bool = False) -> None:
        if not path:
            return
        real = _file_of(path)
        self.paths.add(real)
        if layer:
            self.layers.add(real)
        try:
            st = os.stat(real)
        except OSError:
            return
        self.inodes[(st.st_dev, st.st_ino)] = real

    def holds(self, path: str) -> str | None:
        """The used file that ``path`` is (same real path or same inode), or None."""
        real = _file_of(path)
        if real in self.paths:
            return real
        try:
            st = os.stat(real)
        except OSError:
            return None
        return self.inodes.get((st.st_dev, st.st_ino))

    def under(self, folder: str) -> str | None:
        """A used file inside ``folder`` (at any depth), or None."""
        top = _real_folder(os.path.abspath(folder)).rstrip(os.sep) + os.sep
        return min((p for p in self.paths if p.startswith(top)), default=None)


def _file_of(path: str) -> str:
    """The real path of the file holding ``path`` (a USDZ package's member: the package).

    The folder's real path, joined with the name: links to the file itself are
    matched by inode (:meth:`UsedFiles.holds`); one ``realpath`` per folder keeps
    a stage of 8,192 captures to milliseconds here.
    """
    if path.endswith("]"):
        from pxr import Ar

        while Ar.IsPackageRelativePath(path):
            path = Ar.SplitPackageRelativePathOuter(path)[0]
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(_real_folder(folder), name)


@lru_cache(maxsize=4096)
def _real_folder(folder: str) -> str:
    return os.path.realpath(folder)


def used_files(stage) -> UsedFiles:
    """Every file ``stage`` uses (module doc)."""
    from pxr import Ar, Sdf, Tf, UsdUtils

    _real_folder.cache_clear()  # folders (and their links) as they are now
    root = stage.GetRootLayer()
    found = UsedFiles(root.realPath or root.identifier)
    for layer in stage.GetUsedLayers():
        found.add(layer.realPath, layer=True)

    def note(layer, info):
        found.named.append((layer, info.assetPath))
        return info

    layers, assets, unresolved = [], [], []
    with Ar.ResolverContextBinder(stage.GetPathResolverContext()), Tf.DiagnosticTrap() as trap:
        try:
            layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(root.identifier), note)
        except Tf.ErrorException:
            pass  # a layer USD cannot read: the stage's own layers above still count
        trap.Clear()  # unresolvable paths are the checks' and the bake's to report, not the guard's
    for layer in layers:
        found.add(layer.realPath, layer=True)
    for path in list(assets) + list(unresolved):
        found.add(path)
    return found


def check_outputs(stage, files: Iterable[str] = (), folders: Iterable[str] = (), *, overwrite: bool = False,
                  error: type[Exception] = StageFileConflict, new_layers: Iterable[str] = ()) -> None:
    """Raise ``error`` when a path in ``files`` is a file ``stage`` uses, or a folder in ``folders`` holds one.

    Nothing when ``overwrite`` (the user passed :data:`OVERWRITE_FLAG`), except
    for ``new_layers``: layers the command creates over the stage (the bake's
    layer, ``--fix``'s), which may never replace one of the stage's layers.
    ``error``: the caller's input-error type (its command maps it to exit 2).
    """
    new_layers = list(new_layers)
    if overwrite and not new_layers:
        return
    used = used_files(stage)
    for path in new_layers:
        if used.holds(path) in used.layers:
            raise error(f"{path}: is a layer of the stage ({describe_use(used, used.holds(path))}); a new layer "
                        "never writes over a layer of the stage (it sublayers them): choose another output")
    if overwrite:
        return
    for path in new_layers + list(files):
        hit = used.holds(path)
        if hit:
            raise error(f"{path}: the stage uses this file ({describe_use(used, hit)}); nothing was written "
                        f"(pass {OVERWRITE_FLAG} to write over it)")
    for folder in folders:
        hit = used.under(folder)
        if hit:
            raise error(f"{folder}: this output folder holds {hit}, which the stage uses ({describe_use(used, hit)}); "
                        f"nothing was written (pass {OVERWRITE_FLAG} to write over it)")


def describe_use(used: UsedFiles, real: str) -> str:
    """Who uses the file ``real``: ``"@path@ in <layer>, </Prim>.attr"``, a layer arc, or the root layer."""
    if real == _file_of(used.root):
        return "it is the stage's root layer"
    for layer, authored in used.named:
        if _file_of(_resolve(layer, authored)) != real:
            continue
        sites = _sites(layer, authored)
        where = f", {sites[0]}" + (f" and {len(sites) - 1} more" if len(sites) > 1 else "") if sites else ""
        return f"@{authored}@ in {layer.realPath or layer.identifier}{where}"
    return "a layer or asset of the stage"


def _resolve(layer, authored: str) -> str:
    from pxr import Ar

    anchored = layer.ComputeAbsolutePath(authored)
    return str(Ar.GetResolver().Resolve(anchored)) or anchored


def _holds(value, authored: str) -> bool:
    from pxr import Sdf

    if isinstance(value, Sdf.AssetPath):
        return value.path == authored
    if isinstance(value, Sdf.AssetPathArray) or (isinstance(value, (list, tuple)) and value):
        return any(_holds(v, authored) for v in value)
    return False


def _sites(layer, authored: str) -> list[str]:
    """Where ``layer`` names ``authored``: ``</Prim>.attr`` of asset values, arcs (``a reference on </Prim>``), sublayers."""
    from pxr import Sdf

    sites = ["a sublayer"] if authored in list(layer.subLayerPaths) else []

    def visit(path):
        if path.IsPropertyPath():
            spec = layer.GetAttributeAtPath(path)
            if spec is None:
                return
            values = [spec.default] if spec.HasDefaultValue() else []
            values += [layer.QueryTimeSample(path, t) for t in layer.ListTimeSamplesForPath(path)]
            if any(_holds(v, authored) for v in values):
                sites.append(f"<{path.GetPrimPath()}>.{path.name}")
        elif path.IsPrimPath():
            spec = layer.GetPrimAtPath(path)
            for arc, items in (("reference", spec.referenceList), ("payload", spec.payloadList)):
                if any(i.assetPath == authored for i in items.GetAddedOrExplicitItems()):
                    sites.append(f"a {arc} on <{path}>")

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return sites


__all__ = ["OVERWRITE_FLAG", "OVERWRITE_HELP", "StageFileConflict", "UsedFiles", "used_files", "check_outputs",
           "describe_use"]
