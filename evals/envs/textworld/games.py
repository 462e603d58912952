"""Seeded TextWorld games: task ids, the fixed splits, and the on-disk game cache.

A task id names one generated game: ``tw-s5-o10-q5-seed123`` is the game TextWorld's own
generator (``textworld.generator.make_game``, what ``tw-make custom`` runs) makes with 5
rooms, at least 10 objects, a quest of at most 5 actions and seed 123. Generation is deterministic
per id (the compiled ``.z8`` is byte-identical across processes and hash seeds) and takes
about 2 s (plus a few seconds of warm-up per process), so games are made on first use and cached under
``$WORLDEVOLVER_CACHE/textworld/tw<version>/<task id>/`` (default root ``~/.cache/worldevolver``).

Splits are disjoint seed ranges with 5 rooms and 10 objects; the quest length cycles
3..7 with the seed (``3 + seed % 5``), so every split mixes difficulties:

* ``train``: seeds 0..999 (the agents' demonstrations come from here),
* ``valid``: seeds 10000..10199,
* ``test``: seeds 20000..20199 (the planning task set is the first 30).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from worldevolver.evals.envs.errors import UnknownTaskError

ROOMS, OBJECTS = 5, 10
QUEST_LENGTHS = (3, 4, 5, 6, 7)
SPLIT_SEEDS: dict[str, range] = {
    "train": range(0, 1000),
    "valid": range(10_000, 10_200),
    "test": range(20_000, 20_200),
}
SPLITS = tuple(SPLIT_SEEDS)
_ID_RE = re.compile(r"^tw-s(?P<s>\d+)-o(?P<o>\d+)-q(?P<q>\d+)-seed(?P<seed>\d+)$")
_LIMITS = {"rooms": (1, 20), "objects": (0, 50), "quest_length": (1, 20)}
GAME_FILE = "game.z8"


@dataclass(frozen=True)
class GameSpec:
    """The generator settings of one game."""

    rooms: int
    objects: int
    quest_length: int
    seed: int

    @property
    def task_id(self) -> str:
        """The id naming this game (``tw-s5-o10-q5-seed123``)."""
        return f"tw-s{self.rooms}-o{self.objects}-q{self.quest_length}-seed{self.seed}"


def parse_task_id(task: str) -> GameSpec:
    """The settings named by ``task``.

    Raises:
        UnknownTaskError: the id is malformed or a setting is out of range.
    """
    m = _ID_RE.match(str(task).strip())
    if m is None:
        raise UnknownTaskError(f"TextWorld task id must look like 'tw-s5-o10-q5-seed123', got {task!r}")
    spec = GameSpec(int(m["s"]), int(m["o"]), int(m["q"]), int(m["seed"]))
    for name, (low, high) in _LIMITS.items():
        if not low <= getattr(spec, name) <= high:
            raise UnknownTaskError(f"{name} of {task!r} must be in {low}..{high}")
    return spec


def split_spec(seed: int) -> GameSpec:
    """The game a split assigns to ``seed`` (5 rooms, 10 objects, quest length 3..7)."""
    return GameSpec(ROOMS, OBJECTS, QUEST_LENGTHS[seed % len(QUEST_LENGTHS)], seed)


def split_task_ids(split: str) -> list[str]:
    """The task ids of ``split`` in seed order.

    Raises:
        UnknownTaskError: unknown split.
    """
    if split not in SPLIT_SEEDS:
        raise UnknownTaskError(f"unknown TextWorld split {split!r}; known: {', '.join(SPLITS)}")
    return [split_spec(seed).task_id for seed in SPLIT_SEEDS[split]]


def cache_root() -> Path:
    """``$WORLDEVOLVER_CACHE/textworld/tw<version>`` (default root ``~/.cache/worldevolver``)."""
    import textworld

    env = os.environ.get("WORLDEVOLVER_CACHE")
    base = Path(env).expanduser() if env else Path.home() / ".cache" / "worldevolver"
    return base / "textworld" / f"tw{textworld.__version__}"


def _complete(folder: Path) -> bool:
    return (folder / GAME_FILE).is_file() and (folder / "game.json").is_file()


def generate(spec: GameSpec, folder: Path) -> Path:
    """Generate and compile the game of ``spec`` into ``folder`` (returns the ``.z8`` path).

    Raises:
        UnknownTaskError: TextWorld cannot make a quest with these settings.
    """
    import textworld
    from textworld.generator import QuestGenerationError, compile_game, make_game

    options = textworld.GameOptions()
    options.seeds = spec.seed
    options.nb_rooms, options.nb_objects = spec.rooms, spec.objects
    chaining = options.chaining
    chaining.min_length = chaining.max_length = chaining.max_depth = spec.quest_length
    options.path = str(folder / GAME_FILE)
    options.file_ext = ".z8"
    options.force_recompile = True
    try:
        game = make_game(options)
    except QuestGenerationError as exc:
        raise UnknownTaskError(f"TextWorld cannot generate {spec.task_id}: {exc}") from exc
    return Path(compile_game(game, options))


def ensure_game(task: str, root: Path | None = None) -> Path:
    """The cached ``.z8`` of ``task``, generated on first use.

    The game is generated into a private temporary folder next to its final place and
    renamed there in one step, so concurrent processes never see a half-written game;
    when two race, the loser discards its copy.

    Raises:
        UnknownTaskError: malformed id, or no quest can be generated.
    """
    spec = parse_task_id(task)
    root = root or cache_root()
    final = root / spec.task_id
    if _complete(final):
        return final / GAME_FILE
    root.mkdir(parents=True, exist_ok=True)
    if final.exists():  # an incomplete folder (not made by this module): replace it
        shutil.rmtree(final, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.task_id}.", dir=root))
    try:
        generate(spec, tmp)
        tmp.chmod(0o755)  # mkdtemp makes it private
        try:
            os.rename(tmp, final)
        except OSError:  # another process won the race
            if not _complete(final):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final / GAME_FILE


def prefetch(tasks: list[str], workers: int = 2, root: Path | None = None) -> list[Path]:
    """Generate the games of ``tasks`` not cached yet, ``workers`` processes at a time."""
    from concurrent.futures import ProcessPoolExecutor

    root = root or cache_root()
    todo = [t for t in dict.fromkeys(tasks) if not _complete(root / parse_task_id(t).task_id)]
    if len(todo) > 1 and workers > 1:
        with ProcessPoolExecutor(min(workers, len(todo))) as pool:
            list(pool.map(ensure_game, todo, [root] * len(todo)))
    return [ensure_game(t, root) for t in tasks]
