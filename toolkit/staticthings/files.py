"""Finding the user's --meshes / --textures files."""
from __future__ import annotations

from pathlib import Path

from toolkit.errors import UserError


def list_input_files(folder: str | Path, suffixes: tuple[str, ...], option: str, what: str) -> list[Path]:
    """Files under `folder` (recursively) with one of `suffixes`, sorted; UserError naming
    the option if the folder is missing or holds none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"{option} {folder}: not a folder")
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in suffixes)
    if not files:
        raise UserError(f"{option} {folder}: no {what} ({', '.join(suffixes)}) in it")
    return files
