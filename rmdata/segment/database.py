"""The support database of the paper's segmenter (Sec. 3.4; appendix "Details of Support-Query Matching-Based
Object Part Segmentation"): part description → support pairs (an image showing the part, its binary mask).

On disk, one folder per part under the database root::

    ROOT/database.json             {"schema_version": 1, "kind": "rmdata.support_database",
                                    "parts": [{"description": "drawer handle", "folder": "drawer_handle"}, ...]}
    ROOT/drawer_handle/manifest.json
                                   {"schema_version": 1, "description": "drawer handle", "synonyms": ["drawer pull"],
                                    "pairs": [{"image": "0000.png", "mask": "0000_mask.png", "source": "user",
                                               "camera": null, "seed": null, "width": 640, "height": 480}, ...]}
    ROOT/drawer_handle/0000.png          the support image: 8-bit RGB (PNG, or JPEG as 0000.jpg)
    ROOT/drawer_handle/0000_mask.png     its mask: 8-bit, one channel, only 0 and 255, at least one 255

``source`` is the task a simulator-built pair came from, or "user"; ``camera`` the camera's name and ``seed`` the
episode seed, null for a user's pair.

The JSON files are the database: ``database.json`` names the parts, each ``manifest.json`` its pairs, and files
they do not name are not in it. That is what makes ``add_pair`` crash-safe: it writes the image and the mask under
temporary dotted names (``.0003.png.partial``), fsyncs them, renames them to their final names, and only then
rewrites the manifest (and, for a new part, ``database.json``) atomically (temporary name, fsync, rename). A crash at
any point leaves the database as it was plus, at most, files nothing names, which ``load_database`` and
``validate_database`` ignore and the next ``add_pair`` numbers past. One writer at a time: two processes adding to
the same part at once can lose one's manifest update.

``load_database`` reads the JSON files only (and checks that the files they name exist), so thousands of pairs load
in milliseconds; pixels are read when used (``SupportPair.load``, which checks the pair as it reads it).
``validate_database`` also decodes every image and mask. Both report every problem at once.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rmdata.errors import DatabaseError
from rmdata.format.durable import fsync_path, write_text_atomic
from rmdata.segment import images
from rmdata.segment.text import match_key, slugify

SCHEMA_VERSION = 1
KIND = "rmdata.support_database"
INDEX_NAME = "database.json"
MANIFEST_NAME = "manifest.json"
USER_SOURCE = "user"
_PAIR_FILE = re.compile(r"^(\d{4,})(_mask)?\.(png|jpg)$")
IMAGE_FORMATS = ("png", "jpeg")  # how a support image is stored; masks are always PNG (lossless: only 0 and 255)
JPEG_QUALITY = 92
_SHOWN_PROBLEMS = 3  # how many problems an error's one-line message spells out; ``problems`` holds them all


@dataclass(frozen=True)
class SupportPair:
    """One support image and its mask. ``image`` and ``mask`` are the database root joined with the file names;
    ``width`` and ``height`` the image's size in pixels as the manifest records it."""

    image: Path
    mask: Path
    source: str
    camera: str | None
    seed: int | None
    width: int
    height: int

    def load(self) -> tuple[np.ndarray, np.ndarray]:
        """The pixels: RGB (H, W, 3) uint8 and the mask (H, W) bool. Raises DatabaseError if the files are missing or
        no longer what the manifest says (size, a mask that is not binary or is empty)."""
        rgb, mask, problems = _pair_pixels(self)
        if problems:
            raise _error(f"support pair {self.image}", problems)
        return rgb, mask == 255

    def to_dict(self) -> dict:
        return {"image": self.image.name, "mask": self.mask.name, "source": self.source, "camera": self.camera,
                "seed": self.seed, "width": self.width, "height": self.height}


@dataclass(frozen=True)
class PartEntry:
    """One part: its description (the retrieval key), other names it answers to, its support pairs, and the folder
    (relative to the database root) that holds them."""

    description: str
    synonyms: tuple[str, ...]
    pairs: tuple[SupportPair, ...]
    folder: str

    @property
    def keys(self) -> tuple[str, ...]:
        """Every name retrieval matches this part by: the description first, then the synonyms."""
        return (self.description, *self.synonyms)

    def manifest(self) -> dict:
        return {"schema_version": SCHEMA_VERSION, "description": self.description, "synonyms": list(self.synonyms),
                "pairs": [p.to_dict() for p in self.pairs]}


@dataclass(frozen=True)
class SupportDatabase:
    """A loaded database: its root and its parts, sorted by description."""

    root: Path
    entries: tuple[PartEntry, ...]

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self) -> Iterator[PartEntry]:
        return iter(self.entries)

    @property
    def descriptions(self) -> tuple[str, ...]:
        return tuple(e.description for e in self.entries)

    @property
    def n_pairs(self) -> int:
        return sum(len(e.pairs) for e in self.entries)

    def get(self, description: str) -> PartEntry | None:
        """The part with exactly this description, or None (``retrieval.find_part`` matches loosely)."""
        return next((e for e in self.entries if e.description == description), None)


def _error(subject: str, problems: list[str]) -> DatabaseError:
    shown = "; ".join(problems[:_SHOWN_PROBLEMS])
    more = f" (+{len(problems) - _SHOWN_PROBLEMS} more)" if len(problems) > _SHOWN_PROBLEMS else ""
    n = len(problems)
    return DatabaseError(f"{subject}: {n} problem{'s' if n > 1 else ''}: {shown}{more}", problems)


# -- reading -----------------------------------------------------------------------------------------------------


def _read_json(path: Path, rel: str, problems: list[str]) -> dict | None:
    """A JSON object with this rmdata's schema version, or None with the reason appended to ``problems``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        problems.append(f"{rel}: missing")
        return None
    except (OSError, UnicodeDecodeError) as e:
        problems.append(f"{rel}: cannot be read ({e})")
        return None
    except json.JSONDecodeError as e:
        problems.append(f"{rel}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})")
        return None
    if not isinstance(data, dict):
        problems.append(f"{rel}: holds a JSON {type(data).__name__}, not an object")
        return None
    if data.get("schema_version") != SCHEMA_VERSION:
        problems.append(f"{rel}: schema_version is {data.get('schema_version')!r}, this rmdata reads {SCHEMA_VERSION}")
        return None
    return data


def _plain_name(value: object) -> bool:
    # A manifest names files inside its own folder only: no separators, no "..", no hidden (temporary) names.
    return isinstance(value, str) and bool(value) and "/" not in value and "\\" not in value \
        and not value.startswith(".")


def _text(value: object) -> bool:
    return isinstance(value, str) and bool(value.strip())


def _read_index(root: Path, problems: list[str]) -> list[tuple[str, str]]:
    """(description, folder) for every part ``database.json`` lists well enough to look at."""
    data = _read_json(root / INDEX_NAME, INDEX_NAME, problems)
    if data is None:
        return []
    if data.get("kind") != KIND:
        problems.append(f"{INDEX_NAME}: kind is {data.get('kind')!r}, not {KIND!r}")
    parts = data.get("parts")
    if not isinstance(parts, list):
        problems.append(f"{INDEX_NAME}: 'parts' is not a list")
        return []
    listed: list[tuple[str, str]] = []
    seen_desc: set[str] = set()
    seen_folder: set[str] = set()
    for i, part in enumerate(parts):
        where = f"{INDEX_NAME}: parts[{i}]"
        if not isinstance(part, dict) or not _text(part.get("description")) or not _plain_name(part.get("folder")):
            problems.append(f"{where}: needs a non-empty 'description' and a plain 'folder' name")
            continue
        desc, folder = part["description"], part["folder"]
        if desc in seen_desc:
            problems.append(f"{where}: description {desc!r} is listed twice")
            continue
        if folder in seen_folder:
            problems.append(f"{where}: folder {folder!r} is listed twice")
            continue
        seen_desc.add(desc)
        seen_folder.add(folder)
        listed.append((desc, folder))
    return listed


def _parse_pair(raw: object, where: str, folder: Path, problems: list[str]) -> SupportPair | None:
    if not isinstance(raw, dict):
        problems.append(f"{where}: not a JSON object")
        return None
    bad = []
    for field in ("image", "mask"):
        if not _plain_name(raw.get(field)):
            bad.append(f"'{field}' must be a file name in the part's folder")
    if not _text(raw.get("source")):
        bad.append("'source' must be a task name or 'user'")
    if raw.get("camera") is not None and not _text(raw.get("camera")):
        bad.append("'camera' must be a name or null")
    seed = raw.get("seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        bad.append("'seed' must be an integer or null")
    for field in ("width", "height"):
        v = raw.get(field)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            bad.append(f"'{field}' must be a positive integer")
    if bad:
        problems.append(f"{where}: {'; '.join(bad)}")
        return None
    pair = SupportPair(folder / raw["image"], folder / raw["mask"], raw["source"], raw.get("camera"), seed,
                       raw["width"], raw["height"])
    missing = [p.name for p in (pair.image, pair.mask) if not p.is_file()]
    if missing:
        problems.append(f"{where}: missing file{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
        return None
    return pair


def _read_part(root: Path, description: str, folder: str, problems: list[str]) -> PartEntry | None:
    """One part from its manifest; None if the manifest is unusable. Pairs with problems are left out (and reported)."""
    rel = f"{folder}/{MANIFEST_NAME}"
    data = _read_json(root / folder / MANIFEST_NAME, rel, problems)
    if data is None:
        return None
    if data.get("description") != description:
        problems.append(f"{rel}: description is {data.get('description')!r}, {INDEX_NAME} lists {description!r}")
    synonyms = data.get("synonyms", [])
    if not isinstance(synonyms, list) or not all(_text(s) for s in synonyms):
        problems.append(f"{rel}: 'synonyms' must be a list of non-empty strings")
        synonyms = []
    raw_pairs = data.get("pairs")
    if not isinstance(raw_pairs, list):
        problems.append(f"{rel}: 'pairs' is not a list")
        raw_pairs = []
    elif not raw_pairs:
        problems.append(f"{rel}: the part has no support pairs")
    pairs, used = [], set()
    for i, raw in enumerate(raw_pairs):
        pair = _parse_pair(raw, f"{rel}: pairs[{i}]", root / folder, problems)
        if pair is None:
            continue
        reused = [p.name for p in (pair.image, pair.mask) if p.name in used]
        if reused or pair.image == pair.mask:
            problems.append(f"{rel}: pairs[{i}]: {', '.join(reused) or pair.image.name} already used by another pair")
            continue
        used.update((pair.image.name, pair.mask.name))
        pairs.append(pair)
    return PartEntry(description, tuple(dict.fromkeys(synonyms)), tuple(pairs), folder)


def _key_problems(entries: Iterable[PartEntry]) -> list[str]:
    """Names that retrieval could not tell apart: a description or synonym with no words left once normalised, or
    one that normalises like a name of another part ("drawer handles" beside "the drawer handle")."""
    problems = []
    owner: dict[tuple[str, ...], tuple[str, str]] = {}  # key -> (part description, the name that gave it)
    for entry in entries:
        for name in entry.keys:
            key = match_key(name)
            if not key:
                problems.append(f"{entry.folder}/{MANIFEST_NAME}: {name!r} has no words to match by once stop words "
                                f"and punctuation are dropped")
                continue
            if key in owner and owner[key][0] != entry.description:
                other_desc, other_name = owner[key]
                problems.append(f"{entry.folder}/{MANIFEST_NAME}: {name!r} (of {entry.description!r}) reads the same "
                                f"as {other_name!r} (of {other_desc!r}); a description or synonym may name one part "
                                f"only")
                continue
            owner.setdefault(key, (entry.description, name))
    return problems


def _pair_pixels(pair: SupportPair) -> tuple[np.ndarray | None, np.ndarray | None, list[str]]:
    """Decode a pair and check it against its manifest entry and the stored-mask rules."""
    rgb, problems = images.read_rgb(pair.image)
    mask, mask_read = images.read_stored_mask(pair.mask)
    problems += mask_read
    if rgb is not None and rgb.shape[:2] != (pair.height, pair.width):
        problems.append(f"{pair.image.name}: image is {rgb.shape[1]}x{rgb.shape[0]}, the manifest says "
                        f"{pair.width}x{pair.height}")
    if mask is not None:
        shape = rgb.shape[:2] if rgb is not None else (pair.height, pair.width)
        problems += images.stored_mask_problems(mask, shape, pair.mask.name)
    return rgb, mask, problems


def _pixel_problems(entry: PartEntry) -> list[str]:
    """Decode every pair of ``entry`` and report what ``SupportPair.load`` would refuse."""
    return [f"{entry.folder}/{p}" for pair in entry.pairs for p in _pair_pixels(pair)[2]]


def _scan(root: Path, *, pixels: bool) -> tuple[list[PartEntry], list[str]]:
    problems: list[str] = []
    if not root.is_dir():
        return [], [f"{root}: no such folder"]
    entries = []
    for description, folder in _read_index(root, problems):
        entry = _read_part(root, description, folder, problems)
        if entry is not None:
            entries.append(entry)
    problems += _key_problems(entries)
    if pixels:
        for entry in entries:
            problems += _pixel_problems(entry)
    return sorted(entries, key=lambda e: e.description), problems


def load_database(root: Path | str, *, check_pixels: bool = False) -> SupportDatabase:
    """The database at ``root``, from its JSON files (every named file is checked to exist; with ``check_pixels``,
    also decoded and checked, as ``validate_database`` does). Raises DatabaseError listing every problem."""
    root = Path(root)
    entries, problems = _scan(root, pixels=check_pixels)
    if problems:
        raise _error(f"support database {root}", problems)
    return SupportDatabase(root, tuple(entries))


def validate_database(root: Path | str) -> list[str]:
    """Every problem of the database at ``root`` (empty if there is none), each prefixed with the file it is about,
    relative to ``root``: the JSON files, the files they name, the pixels of every image and mask."""
    return _scan(Path(root), pixels=True)[1]


# -- writing -----------------------------------------------------------------------------------------------------


def _publish(files: dict[Path, bytes]) -> None:
    """Write each file under a dotted temporary name and fsync it, then rename them all into place and fsync the
    folder: the final names appear only once every byte is on disk."""
    temps = {}
    for path, data in files.items():
        tmp = path.with_name(f".{path.name}.partial")
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        temps[path] = tmp
    for path, tmp in temps.items():
        os.replace(tmp, path)
    fsync_path(next(iter(files)).parent)


def _next_number(folder: Path, pairs: Iterable[SupportPair]) -> int:
    # Past every number the manifest uses *and* every final-named pair file present: a crash can leave a pair renamed
    # into place that no manifest names yet, and reusing its number would silently replace it.
    used = [int(m.group(1)) for p in pairs for name in (p.image.name, p.mask.name) if (m := _PAIR_FILE.match(name))]
    used += [int(m.group(1)) for name in os.listdir(folder) if (m := _PAIR_FILE.match(name))]
    return max(used, default=-1) + 1


def _write_index(root: Path, listed: list[tuple[str, str]]) -> None:
    data = {"schema_version": SCHEMA_VERSION, "kind": KIND,
            "parts": [{"description": d, "folder": f} for d, f in listed]}
    write_text_atomic(root / INDEX_NAME, json.dumps(data, indent=2, ensure_ascii=False) + "\n")


def _write_manifest(root: Path, entry: PartEntry) -> None:
    text = json.dumps(entry.manifest(), indent=2, ensure_ascii=False) + "\n"
    write_text_atomic(root / entry.folder / MANIFEST_NAME, text)


def _metadata_problems(description: object, synonyms: tuple, source: object, camera: object,
                       seed: object) -> list[str]:
    problems = []
    if not _text(description):
        problems.append("the description must be a non-empty string")
    elif not match_key(description):
        problems.append(f"the description {description!r} has no words to match by once stop words and "
                        f"punctuation are dropped")
    for s in synonyms:
        if not _text(s):
            problems.append(f"synonym {s!r} must be a non-empty string")
        elif not match_key(s):
            problems.append(f"synonym {s!r} has no words to match by once stop words and punctuation are dropped")
    if not _text(source):
        problems.append(f"source {source!r} must be a task name or {USER_SOURCE!r}")
    if camera is not None and not _text(camera):
        problems.append(f"camera {camera!r} must be a name or None")
    if seed is not None and (not isinstance(seed, int | np.integer) or isinstance(seed, bool)):
        problems.append(f"seed {seed!r} must be an integer or None")
    return problems


def _new_folder(root: Path, description: str, listed: list[tuple[str, str]]) -> str:
    """The folder a new part goes in: its slug, or the slug with a hash of the description where another part has
    the slug already (descriptions that differ only in what a slug drops: "handle" and "抽屉 handle"). A folder
    that no listed part owns but whose manifest holds this description is the leftover of an add_pair that crashed
    before database.json listed the part: it is taken over."""
    slug = slugify(description)
    taken = {f for _, f in listed}
    for folder in (slug, f"{slug}_{hashlib.sha1(description.encode('utf-8')).hexdigest()[:8]}"):
        manifest = root / folder / MANIFEST_NAME
        if folder in taken:
            continue
        if not manifest.exists():
            return folder
        found = _read_json(manifest, "", [])
        if found is not None and found.get("description") == description:
            return folder
    raise DatabaseError(f"support database {root}: no free folder for {description!r} ({slug}/ and its hashed "
                        f"variant are taken by parts {INDEX_NAME} does not list); move them away")


def _open_part(root: Path, description: str) -> tuple[list[tuple[str, str]], PartEntry, bool]:
    """The index, the part to add to (its pairs so far; a fresh one if new) and whether the index lists it.
    Refuses to write into a database whose index or this part's manifest is broken."""
    problems: list[str] = []
    listed = _read_index(root, problems) if (root / INDEX_NAME).exists() else []
    if problems:
        raise _error(f"support database {root}", problems)
    folder = dict(listed).get(description)
    is_listed = folder is not None
    if folder is None:
        folder = _new_folder(root, description, listed)
        if not (root / folder / MANIFEST_NAME).exists():
            return listed, PartEntry(description, (), (), folder), False
    # A listed part (a missing manifest is refused, not rewritten: its pairs would be lost), or a crash's leftover.
    entry = _read_part(root, description, folder, problems)
    if problems or entry is None:
        raise _error(f"support database {root}: cannot add to {folder}/", problems)
    return listed, entry, is_listed


def _check_names(root: Path, listed: list[tuple[str, str]], entry: PartEntry) -> None:
    """Refuse names another part already answers to. Reads the other manifests: done only when names are new."""
    problems: list[str] = []
    owner: dict[tuple[str, ...], tuple[str, str]] = {}  # key -> (part description, the name that gave it)
    for d, f in listed:
        other = _read_part(root, d, f, problems) if d != entry.description else None
        for name in other.keys if other is not None else ():
            owner.setdefault(match_key(name), (d, name))
    if problems:
        raise _error(f"support database {root}", problems)
    clashes = [f"{name!r} reads the same as {owner[k][1]!r}, a name of {owner[k][0]!r}" + (
               f"; add the pair to {owner[k][0]!r} instead" if name == entry.description else "")
               for name in entry.keys if (k := match_key(name)) in owner]
    if clashes:
        raise _error(f"cannot add {entry.description!r}", clashes)


def _add(root: Path, description: str, rgb: np.ndarray, mask: np.ndarray, synonyms: tuple[str, ...], source: str,
         camera: str | None, seed: int | None, image_format: str) -> SupportPair:
    if not root.is_dir():
        root.mkdir(parents=True)
        fsync_path(root.parent)
    listed, entry, is_listed = _open_part(root, description)
    new_synonyms = tuple(s for s in dict.fromkeys(synonyms) if s not in entry.keys)
    entry = PartEntry(description, entry.synonyms + new_synonyms, entry.pairs, entry.folder)
    if not is_listed or new_synonyms:
        _check_names(root, listed, entry)
    folder = root / entry.folder
    if not folder.is_dir():
        folder.mkdir()
        fsync_path(root)  # the new folder's own name, so that the files inside cannot outlive it
    n = _next_number(folder, entry.pairs)
    jpeg = image_format == "jpeg"
    pair = SupportPair(folder / f"{n:04d}.{'jpg' if jpeg else 'png'}", folder / f"{n:04d}_mask.png", source, camera,
                       None if seed is None else int(seed), int(rgb.shape[1]), int(rgb.shape[0]))
    image = images.encode_jpeg(rgb, JPEG_QUALITY) if jpeg else images.encode_png(rgb)
    _publish({pair.image: image, pair.mask: images.encode_png(mask.astype(np.uint8) * 255)})
    _write_manifest(root, PartEntry(description, entry.synonyms, (*entry.pairs, pair), entry.folder))
    if not is_listed:
        _write_index(root, [*listed, (description, entry.folder)])
    return pair


def add_pair_arrays(root: Path | str, description: str, rgb: np.ndarray, mask: np.ndarray, *,
                    synonyms: Iterable[str] = (), source: str = USER_SOURCE, camera: str | None = None,
                    seed: int | None = None, image_format: str = "png") -> SupportPair:
    """Add one support pair from arrays: ``rgb`` (H, W, 3) uint8 in RGB order, ``mask`` (H, W) bool, or uint8 grey
    thresholded at 127 (values above it are the part). ``image_format`` "png" keeps the image lossless, "jpeg"
    (quality ``JPEG_QUALITY``) a quarter of the size for rendered frames. Creates the part (and the database) if new
    and adds
    ``synonyms`` the part does not have yet. Refuses, with every problem at once (DatabaseError), a mask of another
    size than the image, an empty mask, bad metadata, or names another part answers to. Crash-safe (module doc)."""
    if isinstance(synonyms, str):  # tuple("drawer pull") would make every letter a synonym
        raise DatabaseError(f"cannot add a support pair for {description!r}: synonyms must be a list of names, not "
                            f"one string ({synonyms!r})")
    synonyms = tuple(synonyms)
    problems = _metadata_problems(description, synonyms, source, camera, seed) + images.rgb_problems(rgb)
    if image_format not in IMAGE_FORMATS:
        problems.append(f"image_format must be one of {', '.join(IMAGE_FORMATS)}, not {image_format!r}")
    binary, mask_problems = images.as_binary_mask(mask)
    problems += mask_problems
    if binary is not None and isinstance(rgb, np.ndarray) and rgb.ndim >= 2 and binary.shape != rgb.shape[:2]:
        problems.append(f"mask is {binary.shape[1]}x{binary.shape[0]}, the image is {rgb.shape[1]}x{rgb.shape[0]}")
    if problems:
        raise _error(f"cannot add a support pair for {description!r}", problems)
    return _add(Path(root), description, rgb, binary, synonyms, source, camera, seed, image_format)


def add_pair(root: Path | str, description: str, image_path: Path | str, mask_path: Path | str, *,
             synonyms: Iterable[str] = (), source: str = USER_SOURCE, camera: str | None = None,
             seed: int | None = None) -> SupportPair:
    """Add one support pair from image files (any format cv2 reads). The image is stored as 8-bit RGB PNG (alpha
    dropped); the mask must be grey (one channel, or R = G = B) and is thresholded at 127, so an anti-aliased mask is
    accepted and a colour mask refused. Otherwise as ``add_pair_arrays``."""
    image_path, mask_path = Path(image_path), Path(mask_path)
    rgb, problems = images.read_rgb(image_path)
    grey, mask_problems = images.grey_mask_from_file(mask_path)
    problems += mask_problems
    if problems:
        raise _error(f"cannot add a support pair for {description!r}", problems)
    return add_pair_arrays(root, description, rgb, grey, synonyms=synonyms, source=source, camera=camera, seed=seed)


__all__ = ["INDEX_NAME", "MANIFEST_NAME", "SCHEMA_VERSION", "PartEntry", "SupportDatabase", "SupportPair", "add_pair",
           "add_pair_arrays", "load_database", "validate_database"]
