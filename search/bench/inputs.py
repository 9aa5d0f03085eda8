"""The digest of the files an env reads, so that a resumed run is keyed by the model, not its path string.

`--env-option model=arm.xml` names a file: the same string run from another
folder, or after the file was edited, is another arm. `inputs_digest` reads
what the arm env reads (the MJCF or URDF file, every file it `<include>`s,
the mesh, texture, height-field and skin files it loads; or an `arm=` JSON
parameter file; or, for MJCF text, the assets it loads from `assets=`) and
returns the SHA-256 of their bytes, which the benchmark files in the run's
key (`record.INPUTS_KEY`). Envs that read no file (the planar chains, the
shipped arms) have no digest, and their results files are unchanged.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: The spec lists whose elements load a file, with the compiler folder their relative paths start from.
_ASSET_LISTS = (("meshes", "meshdir"), ("hfields", "meshdir"), ("skins", "meshdir"), ("textures", "texturedir"))


def _is_text(model: Any) -> bool:
    return isinstance(model, str) and model.lstrip().startswith("<")


def _includes(name: str, path: Path, root: Path, seen: set[Path]) -> list[tuple[str, Path | None]]:
    """(name as written, file) of `path` and of every file its `<include file=...>` elements name, recursively
    (MuJoCo 4 resolves a relative name from the including file's folder; the main file's, `root`, is tried
    next), each once, in the order met; the file None for one found in neither."""
    path = path.resolve()
    if path in seen:
        return []
    if not path.is_file():
        return [(name, None)]
    seen.add(path)
    try:
        tree = ET.parse(path).getroot()
    except ET.ParseError:  # not XML (MuJoCo read it, so it is a format it parses itself): its bytes are all
        return [(name, path)]
    return [(name, path), *_included(tree, path.parent, root, seen)]


def _included(tree: ET.Element, folder: Path, root: Path, seen: set[Path]) -> list[tuple[str, Path | None]]:
    """The files the `<include>` elements of `tree` (read from `folder`) name, recursively (`_includes`)."""
    out: list[tuple[str, Path | None]] = []
    for el in tree.iter("include"):
        inc = el.get("file")
        if inc:
            candidates = [Path(inc)] if Path(inc).is_absolute() else [folder / inc, root / inc]
            found = next((c for c in candidates if c.is_file()), candidates[0])
            out += _includes(inc, found, root, seen)
    return out


def _asset_files(spec: Any) -> list[tuple[str, Path | None]]:
    """(name as written, the file it resolves to or None when not found) of every asset file the spec loads."""
    base = Path(spec.modelfiledir or ".")
    out: list[tuple[str, Path | None]] = []
    for listing, folder_attr in _ASSET_LISTS:
        folder = getattr(spec.compiler, folder_attr, "") or getattr(spec, folder_attr, "") or ""
        for el in getattr(spec, listing, []):
            names = [getattr(el, "file", "")] + list(getattr(el, "cubefiles", []) or [])
            for name in (n for n in names if n):
                candidates = [Path(name)] if Path(name).is_absolute() else [base / folder / name, base / name]
                found = next((c for c in candidates if c.is_file()), None)
                out.append((name, found))
    return out


def inputs_digest(options: Mapping[str, Any]) -> str:
    """The SHA-256 (hex) of the files the arm env of these options reads; "" when it reads none.

    Takes the env options of one run (`model`, `assets`, `arm` are the ones that name files). The bytes of
    each file, in the order the model names them, go into the digest with their names as written (not the
    folder they are in: the same files elsewhere are the same model). An asset not found where MuJoCo looks
    or an included file not found where MuJoCo looks (it compiled, so it is loaded another way) puts the
    model's expanded XML (`MjSpec.to_xml`, every include inlined) in as well.

    Raises:
        ValueError: MuJoCo cannot read the model (the env refuses it first in a benchmark's plan).
    """
    h = hashlib.sha256()
    read_any = False

    def add(tag: str, name: str, data: bytes) -> None:
        for part in (tag.encode(), name.encode("utf-8", "surrogateescape"), len(data).to_bytes(8, "big"), data):
            h.update(part)

    model, assets, arm = options.get("model"), options.get("assets"), options.get("arm")
    if isinstance(model, (str, Path)):
        from osc_env.arm.load import read_spec

        spec, given_text = read_spec(model, assets)
        if given_text:  # the text itself is in the options; what it includes (from the working folder) is not
            try:
                included = _included(ET.fromstring(str(model)), Path("."), Path("."), set())
            except ET.ParseError:
                included = []
        else:  # nor are a file's bytes
            main = Path(str(model))
            included = _includes(main.name, main, main.resolve().parent, set())
            read_any = True
        files = [("include", n, f) for n, f in included]
        files += [("asset", n, f) for n, f in _asset_files(spec)]
        for tag, name, found in files:
            if found is not None:
                add(tag, name, found.read_bytes())
        if any(found is None for _, _, found in files):
            spec.compile()
            add("expanded", "", spec.to_xml().encode())
        read_any = read_any or bool(files)
    if isinstance(arm, (str, Path)) and not _shipped(arm) and Path(str(arm)).is_file():
        add("arm", Path(str(arm)).name, Path(str(arm)).read_bytes())
        read_any = True
    return h.hexdigest() if read_any else ""


def _shipped(arm: str | Path) -> bool:
    from osc_env.arm.build import SHIPPED_ARMS

    return isinstance(arm, str) and arm in SHIPPED_ARMS
