"""Where the ALFWorld game files come from: the packaged archive or ``ALFWORLD_DATA``.

The package ships ``data/alfworld_games.tar.xz`` (394 real games: ``game.tw-pddl`` +
``traj_data.json`` of ``valid_unseen``, ``valid_seen`` and a 120-game ``train`` sample)
with a sha256 manifest. On first use it is extracted into
``$WORLDEVOLVER_CACHE/alfworld/<sha-prefix>`` (default cache root
``~/.cache/worldevolver``) and every file is checked against the manifest; a corrupt or
partial extraction is removed and redone. ``ALFWORLD_DATA`` may instead point at a full
``alfworld-download`` tree, whose games live under ``json_2.1.1/<split>`` and are used
unchanged.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tarfile
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from worldevolver.evals.envs.errors import DataRootError, UnknownTaskError

SPLITS = ("train", "valid_seen", "valid_unseen")
ARCHIVE_NAME = "alfworld_games.tar.xz"
MANIFEST_NAME = "alfworld_games.manifest.json"
GAME_FILE = "game.tw-pddl"
TRAJ_FILE = "traj_data.json"
_MARKER = ".verified"
_VERIFIED: set[Path] = set()
_ALFWORLD_DEFAULT = Path(
    "~/.cache/alfworld"
).expanduser()  # what ``import alfworld`` sets  # cache dirs verified in this process


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def cache_root() -> Path:
    """``$WORLDEVOLVER_CACHE`` or ``~/.cache/worldevolver``."""
    env = os.environ.get("WORLDEVOLVER_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "worldevolver"


def _data_file(name: str) -> Path:
    return Path(str(resources.files("worldevolver.evals").joinpath("data", name)))


def load_manifest() -> dict:
    """The packaged archive's manifest (``archive_sha256``, ``splits``, ``files``)."""
    path = _data_file(MANIFEST_NAME)
    if not path.is_file():
        raise DataRootError(f"packaged ALFWorld manifest not found at {path}")
    return json.loads(path.read_text())


def _verify_tree(folder: Path, files: dict[str, str]) -> str | None:
    """None if every manifest file is present with its checksum, else the first problem."""
    for rel, digest in files.items():
        path = folder / rel
        if not path.is_file():
            return f"missing {rel}"
        if sha256_file(path) != digest:
            return f"checksum mismatch for {rel}"
    return None


def _extract(archive: Path, target: Path, files: dict[str, str]) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=target.parent))
    try:
        with tarfile.open(archive, "r:xz") as tar:
            tar.extractall(tmp, filter="data")
        problem = _verify_tree(tmp, files)
        if problem:
            raise DataRootError(f"packaged ALFWorld archive {archive} is corrupt: {problem}")
        (tmp / _MARKER).write_text(load_manifest()["archive_sha256"])
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def ensure_packaged_games() -> Path:
    """Extract (if needed) and verify the packaged games; return their folder.

    Raises:
        DataRootError: the archive or manifest is missing, or the archive fails its checksum.
    """
    manifest = load_manifest()
    archive = _data_file(manifest["archive"])
    target = cache_root() / "alfworld" / manifest["archive_sha256"][:12]
    if target in _VERIFIED and (target / _MARKER).is_file():
        return target
    files: dict[str, str] = manifest["files"]
    if target.is_dir() and (target / _MARKER).is_file() and _verify_tree(target, files) is None:
        _VERIFIED.add(target)
        return target
    if not archive.is_file():
        raise DataRootError(f"packaged ALFWorld archive not found at {archive}")
    if sha256_file(archive) != manifest["archive_sha256"]:
        raise DataRootError(f"packaged ALFWorld archive {archive} does not match its manifest sha256")
    _extract(archive, target, files)
    _VERIFIED.add(target)
    return target


def _playable(game_dir: Path) -> bool:
    """AlfredTWEnv.collect_game_files' filter: no movable/Sliced, traj present, solvable."""
    if "movable" in str(game_dir) or "Sliced" in str(game_dir):
        return False
    if not (game_dir / TRAJ_FILE).is_file() or not (game_dir / GAME_FILE).is_file():
        return False
    try:
        return bool(json.loads((game_dir / GAME_FILE).read_text()).get("solvable", True))
    except (OSError, json.JSONDecodeError):
        return False


@dataclass(frozen=True)
class AlfworldGames:
    """A folder of ALFWorld games laid out as ``<split>/<task>/<trial>/game.tw-pddl``.

    Task ids are the trial folders relative to ``root``, e.g.
    ``"valid_seen/pick_two_obj_and_place-AlarmClock-None-Desk-307/trial_T2019..."``.
    """

    root: Path
    source: str  # "packaged", "ALFWORLD_DATA" or "folder"

    def task_ids(self, split: str) -> list[str]:
        """Sorted task ids of ``split``."""
        if split not in SPLITS:
            raise UnknownTaskError(f"unknown ALFWorld split {split!r}; known: {', '.join(SPLITS)}")
        listing = self.root / f"{split}.txt"
        if listing.is_file():
            rels = [line.strip() for line in listing.read_text().splitlines() if line.strip()]
            return sorted(str(Path(rel).parent) for rel in rels)
        split_dir = self.root / split
        if not split_dir.is_dir():
            raise DataRootError(f"no ALFWorld split folder {split_dir}")
        dirs = sorted(p.parent for p in split_dir.glob(f"*/*/{GAME_FILE}"))
        return [str(d.relative_to(self.root)) for d in dirs if _playable(d)]

    def game_file(self, task_id: str) -> Path:
        """The ``game.tw-pddl`` of ``task_id``.

        Raises:
            UnknownTaskError: no such game under ``root``.
        """
        rel = Path(str(task_id))
        path = self.root / rel / GAME_FILE
        if rel.is_absolute() or ".." in rel.parts or not path.is_file():
            raise UnknownTaskError(f"unknown ALFWorld game {task_id!r} (looked for {path})")
        return path


def _has_games(root: Path) -> bool:
    root = root / "json_2.1.1" if (root / "json_2.1.1").is_dir() else root
    return any((root / s).is_dir() for s in SPLITS)


def alfworld_data_env() -> str | None:
    """``$ALFWORLD_DATA``, or None when unset or only alfworld's own empty default.

    Importing ``alfworld`` sets ``ALFWORLD_DATA`` to ``~/.cache/alfworld`` (and creates
    it) when the user did not; that default counts as unset unless it holds games.
    """
    value = os.environ.get("ALFWORLD_DATA")
    if not value:
        return None
    path = Path(value).expanduser()
    if path == _ALFWORLD_DEFAULT and not _has_games(path):
        return None
    return value


def resolve_games(data_root: str | Path | None = None) -> AlfworldGames:
    """Pick the game folder: ``data_root``, else ``$ALFWORLD_DATA``, else the packaged archive.

    ``data_root`` / ``ALFWORLD_DATA`` may be an ``alfworld-download`` tree (with
    ``json_2.1.1/``) or a folder that directly holds the split folders.

    Raises:
        DataRootError: the folder given does not exist or holds no split folder.
    """
    given, source = (data_root, "folder") if data_root is not None else (alfworld_data_env(), "ALFWORLD_DATA")
    if not given:
        return AlfworldGames(ensure_packaged_games(), "packaged")
    root = Path(given).expanduser()
    if (root / "json_2.1.1").is_dir():
        root = root / "json_2.1.1"
    if not root.is_dir() or not _has_games(root):
        raise DataRootError(
            f"ALFWorld data root {given!r} ({source}) has no {'/'.join(SPLITS)} folder "
            "(expected an alfworld-download tree with json_2.1.1/ or split folders)"
        )
    return AlfworldGames(root, source)
