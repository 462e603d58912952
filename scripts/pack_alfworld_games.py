#!/usr/bin/env python
"""Pack the offline ALFWorld games into ``evals/data/alfworld_games.tar.xz`` + manifest.

Reads ``/work/shared/data/alfworld`` (or ``--src``): the games listed in
``{valid_unseen,valid_seen,train}.txt``, only ``game.tw-pddl`` and ``traj_data.json``,
keeping the relative folder layout, plus the three split lists. The tar is reproducible
(sorted members, zeroed owners and mtimes); the manifest records the archive sha256 and
every member's sha256.

Usage: python scripts/pack_alfworld_games.py [--src DIR] [--out-dir evals/data]
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import lzma
import tarfile
from pathlib import Path

from worldevolver.evals.envs.alfworld.data import ARCHIVE_NAME, GAME_FILE, MANIFEST_NAME, TRAJ_FILE

SPLITS = ("valid_unseen", "valid_seen", "train")
MEMBERS = (GAME_FILE, TRAJ_FILE)


def collect(src: Path) -> dict[str, list[str]]:
    """Split -> relative paths of the files to pack (the split list first)."""
    out: dict[str, list[str]] = {}
    for split in SPLITS:
        rels = [f"{split}.txt"]
        for line in (src / f"{split}.txt").read_text().splitlines():
            if line.strip():
                game_dir = Path(line.strip()).parent
                rels.extend(str(game_dir / m) for m in MEMBERS)
        out[split] = rels
    return out


def _add(tar: tarfile.TarFile, src: Path, rel: str) -> str:
    data = (src / rel).read_bytes()
    info = tarfile.TarInfo(rel)
    info.size, info.mtime, info.mode = len(data), 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))
    return hashlib.sha256(data).hexdigest()


def pack(src: Path, out_dir: Path) -> dict:
    """Write the archive and manifest; return the manifest."""
    groups = collect(src)
    rels = sorted({rel for group in groups.values() for rel in group})
    archive = out_dir / ARCHIVE_NAME
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    with (
        lzma.open(archive, "wb", preset=9 | lzma.PRESET_EXTREME) as xz,
        tarfile.open(fileobj=xz, mode="w", format=tarfile.PAX_FORMAT) as tar,
    ):
        for rel in rels:
            files[rel] = _add(tar, src, rel)
    manifest = {
        "archive": archive.name,
        "archive_sha256": hashlib.sha256(archive.read_bytes()).hexdigest(),
        "archive_bytes": archive.stat().st_size,
        "source": "real ALFWorld 0.4.x games (see /work/shared/data/alfworld/README.md for provenance)",
        "splits": {split: (len(group) - 1) // len(MEMBERS) for split, group in groups.items()},
        "files": files,
    }
    (out_dir / MANIFEST_NAME).write_text(
        json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    )
    return manifest


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", type=Path, default=Path("/work/shared/data/alfworld"))
    parser.add_argument(
        "--out-dir", type=Path, default=Path(__file__).resolve().parents[1] / "evals" / "data"
    )
    args = parser.parse_args()
    manifest = pack(args.src, args.out_dir)
    print(
        f"wrote {args.out_dir / manifest['archive']}: {manifest['archive_bytes']} bytes, "
        f"{len(manifest['files'])} files, splits {manifest['splits']}, sha256 {manifest['archive_sha256']}"
    )


if __name__ == "__main__":
    main()
