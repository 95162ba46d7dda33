"""The crash-safe episode store: one MCAP file per episode, written with foxglove-sdk, read back with ``mcap``.

Crash safety rests on three rules. (1) An id is reserved by creating its hidden temporary file
``.<id>.mcap.partial`` with O_CREAT|O_EXCL, which the kernel grants to exactly one caller, thread or process.
(2) Everything is written into that partial file, fsynced, read back and compared with what was written, and only
then given its final name, atomically and never over an existing file. (3) The very last message,
``/rmdata/episode``, proves the file complete; a reader also demands the MCAP footer and checks every CRC. So a killed
writer leaves at worst a ``.partial`` leftover, which every reader ignores, and a file with a final name is always
whole.

Each file gets its own ``foxglove.Context``: the SDK otherwise logs to one process-wide context, and two episodes
written at once in two threads would each receive the other's messages.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, SceneUpdateChannel
from foxglove.mcap import MCAPWriteOptions
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.records import Metadata
from mcap.records import Schema as McapSchema
from mcap.stream_reader import StreamReader

from rmdata.errors import EpisodeFormatError, RmdataError
from rmdata.format import foxglove_msgs as fm
from rmdata.format.durable import fsync_path
from rmdata.format.foxglove_msgs import (
    EPISODE,
    HINT,
    IMAGE_TOPIC,
    JSON_CHANNELS,
    PARTS_TOPIC,
    ROUND_TOPICS,
    TF_TOPIC,
    USER,
    json_schema,
)
from rmdata.records import SCHEMA_VERSION, Episode, EpisodeMeta, Message

MCAP_MAGIC = b"\x89MCAP0\r\n"
FAILED_DIR = "failed"
META_NAME = "rmdata.episode"
SCHEMA_META_NAME = "rmdata.schema"


class EpisodeExistsError(RmdataError, FileExistsError):
    """A finished episode file (or another writer's partial file) already holds this id; nothing was overwritten."""


@dataclass
class ValidationReport:
    """What ``validate_path`` found. ``problems`` pairs a file (or the directory) with one message."""

    files_checked: int = 0
    valid: int = 0
    problems: list[tuple[str, str]] = field(default_factory=list)
    ignored_partials: list[str] = field(default_factory=list)
    unreadable: list[str] = field(default_factory=list)  # files not even readable as MCAP (a subset of problems)

    @property
    def ok(self) -> bool:
        return not self.problems


# ------------------------------------------------------------------------------------------------ ids and names
def _id_patterns(prefix: str) -> tuple[re.Pattern[str], re.Pattern[str]]:
    p = re.escape(prefix)
    return re.compile(rf"^{p}_(\d+)\.mcap$"), re.compile(rf"^\.{p}_(\d+)\.mcap\.partial$")


def partial_path(directory: Path, episode_id: str) -> Path:
    """Where the temporary file of ``episode_id`` lives while it is written."""
    return Path(directory) / f".{episode_id}.mcap.partial"


def _id_key(path: Path) -> tuple[str, int, str]:
    # Numeric order, so ep_1000000 sorts after ep_999999 even though the zero padding runs out.
    m = re.match(r"^(.*?)_(\d+)$", path.stem)
    return (m.group(1), int(m.group(2)), path.name) if m else (path.stem, -1, path.name)


def reserve_episode_id(directory: Path, prefix: str = "ep") -> tuple[str, Path]:
    """Reserve the next free episode id in ``directory`` and return (id, partial path).

    The next id follows the highest one among finished files, partial leftovers and the ``failed/`` subfolder, so
    ids never repeat, not even after a crash. The reservation is the O_EXCL creation of the partial file, so
    concurrent collectors (threads or processes) never get the same id.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    done_re, partial_re = _id_patterns(prefix)
    folders = [directory, directory / FAILED_DIR]
    highest = 0
    for folder in folders:
        if folder.is_dir():
            for name in os.listdir(folder):
                m = done_re.match(name) or partial_re.match(name)
                if m:
                    highest = max(highest, int(m.group(1)))
    n = highest + 1
    while True:
        episode_id = f"{prefix}_{n:06d}"
        partial = partial_path(directory, episode_id)
        try:
            os.close(os.open(partial, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            n += 1
            continue
        # Another writer may have published this id between our scan and our create (its partial was already
        # renamed away): a finished file wins, so give the reservation back and move on.
        if any((f / f"{episode_id}.mcap").exists() for f in folders):
            partial.unlink(missing_ok=True)
            n += 1
            continue
        return episode_id, partial


# ------------------------------------------------------------------------------------------------ writing
# json.dumps(obj, ensure_ascii=False) builds this very encoder on every call; one kept gives the same text.
_ENCODE = json.JSONEncoder(ensure_ascii=False).encode


def _dumps(obj: Any) -> bytes:
    return _ENCODE(obj).encode("utf-8")


def episode_problems(episode: Episode) -> list[str]:
    """Consistency problems of an in-memory episode (the same rules ``load_episode`` enforces on read)."""
    problems: list[str] = []
    idx = [r.index for r in episode.rounds]
    if len(set(idx)) != len(idx):
        problems.append(f"duplicate round indices: {sorted(i for i, c in Counter(idx).items() if c > 1)}")
    elif idx != sorted(idx):
        problems.append(f"round indices are not increasing: {idx}")
    if episode.meta.n_rounds != len(episode.rounds):
        problems.append(f"meta.n_rounds is {episode.meta.n_rounds} but the episode has {len(episode.rounds)} rounds")
    if episode.meta.schema_version != SCHEMA_VERSION:
        problems.append(f"meta.schema_version is {episode.meta.schema_version}, this rmdata writes {SCHEMA_VERSION}")
    for r in episode.rounds:
        if r.image is not None and r.image.format not in ("jpeg", "png"):
            problems.append(f"round {r.index}: image format {r.image.format!r} is not 'jpeg' or 'png'")
    return problems


@dataclass
class _Written:
    """What ``_write_mcap`` put in a file: its metadata records and every message as (topic, log time, bytes), in
    the order logged, which is the order the file holds them in."""

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)


@functools.cache
def _json_schemas() -> dict[str, foxglove.Schema]:
    """Each JSON channel's schema as the SDK makes it of a dict schema (its title as the name, "jsonschema", the
    dict's JSON), made once: made for every channel of every file, they were half the cost of opening one."""
    out = {}
    for topic in JSON_CHANNELS:
        schema = json_schema(topic)
        out[topic] = foxglove.Schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
    return out


def _write_mcap(fileobj: Any, episode: Episode) -> _Written:
    ctx = foxglove.Context()
    # Single-threaded zstd: episode files are small, and collectors already run one writer per core.
    writer = foxglove.open_mcap(fileobj, context=ctx, writer_options=MCAPWriteOptions(compression_threads=0))
    channels: list[Any] = []
    written = _Written()

    def metadata(name: str, records: dict[str, str]) -> None:
        writer.write_metadata(name, records)
        written.metadata[name] = records

    def log(channel: Any, topic: str, message: Any, t: int) -> None:
        channel.log(message, log_time=t)
        # The typed channels encode with the SDK's protobuf encoder, which ``encode`` is.
        written.messages.append((topic, t, message if isinstance(message, bytes) else message.encode()))

    try:
        # MCAP metadata values are strings: each field JSON-encoded, so types survive (seed stays an int).
        metadata(META_NAME, {k: json.dumps(v, ensure_ascii=False) for k, v in episode.meta.to_dict().items()})
        metadata(SCHEMA_META_NAME, {"schema_version": str(SCHEMA_VERSION),
                                    "rmdata_version": episode.meta.rmdata_version})
        image_ch = CompressedImageChannel(IMAGE_TOPIC, context=ctx)
        parts_ch = SceneUpdateChannel(PARTS_TOPIC, context=ctx)
        tf_ch = FrameTransformsChannel(TF_TOPIC, context=ctx)
        js = {t: foxglove.Channel(t, schema=schema, message_encoding="json", context=ctx)
              for t, schema in _json_schemas().items()}
        channels = [image_ch, parts_ch, tf_ch, *js.values()]
        times = fm.round_times_ns(episode)
        for r, t in zip(episode.rounds, times, strict=True):
            # All messages of a round share its log time: that is how a reader pairs the image with its round.
            for topic, payload in fm.round_json(r):
                log(js[topic], topic, _dumps(payload), t)
                if topic == USER and r.image is not None:
                    log(image_ch, IMAGE_TOPIC, fm.compressed_image(r.image, t), t)
            log(parts_ch, PARTS_TOPIC, fm.scene_update(r.scene, t), t)
            log(tf_ch, TF_TOPIC, fm.gripper_transforms(r.scene.gripper, t), t)
        end = times[-1] + 1 if times else (fm.created_ns(episode.meta.created) or 0)
        # Last, and after every round: its presence is the writer's "complete" mark.
        log(js[EPISODE], EPISODE, _dumps(fm.episode_json(episode)), end)
    finally:
        writer.close()
        # foxglove.Channel registers every instance in a module-global dict (for foxglove.log on the global
        # context) and never removes it: ~8 KB per episode, forever. These channels live on a private context,
        # so dropping them from that registry is harmless, and keeps long collection runs flat in memory.
        registry = getattr(getattr(foxglove, "channel", None), "_channels_by_id", None)
        for ch in channels:
            ch.close()
            if isinstance(registry, dict) and isinstance(ch, foxglove.Channel):
                registry.pop(ch.id(), None)
    return written


def _read_back_problems(path: Path, written: _Written) -> list[str]:
    """Whether ``path`` holds exactly what was written: one linear pass over the file with every CRC checked (as
    ``load_episode`` reads it), the channels' schemas and encodings the reader expects, the metadata records equal,
    and every message, in order, with its topic, log time and bytes.

    Equal bytes mean that the file decodes as the in-memory episode encodes, so the messages are not decoded again
    here (that cost ~1 ms an episode, a third of writing it): that encoding and decoding agree is the store's
    round-trip property, which tests/format/test_store.py holds for every kind of field (hints, parse errors,
    teacher mistakes, missing images, PNG and JPEG, failed and empty episodes), and every later read validates
    the file whole (``load_episode``)."""
    scan, fatal = _scan(path)
    if scan is None:
        return [fatal or "unreadable"]
    problems: list[str] = []
    fm.check_channels(scan, problems)
    if scan.metadata != written.metadata:
        problems.append(f"the metadata records read back differ from those written ({sorted(scan.metadata)})")
    held = [(scan.topic(m), m.log_time, bytes(m.data)) for m in scan.messages]
    if held != written.messages:
        n = min(len(held), len(written.messages))
        k = next((i for i in range(n) if held[i] != written.messages[i]), n)
        problems.append(f"{len(held)} messages read back for {len(written.messages)} written; the first to differ "
                        f"is number {k}")
    return problems


def _publish(partial: Path, final: Path) -> None:
    """Give ``partial`` the name ``final`` atomically, never replacing an existing file.

    A hard link fails with EEXIST if ``final`` exists, so no window exists in which a finished file could be
    clobbered; ``os.replace`` (after an existence check) is the fallback for filesystems without hard links.
    A crash between link and unlink leaves a complete file plus a stale partial, which readers ignore.
    """
    try:
        os.link(partial, final)
    except FileExistsError:
        raise EpisodeExistsError(f"{final.name} already exists; a finished episode is never rewritten") from None
    except OSError as e:
        if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK, errno.ENOSYS):
            raise
        if final.exists():
            raise EpisodeExistsError(f"{final.name} already exists; a finished episode is never rewritten") from None
        os.replace(partial, final)
    else:
        os.unlink(partial)


def write_episode(directory: Path, episode: Episode, partial: Path | None = None, *, verify: bool = True) -> Path:
    """Write ``episode`` to ``<directory>/<episode_id>.mcap`` crash-safely and return that path.

    ``partial`` is the file ``reserve_episode_id`` returned (it may live in the parent of ``directory``, e.g. when
    a failed episode goes to ``failed/``); without it the partial file is created here with O_EXCL. The data is
    written into the partial file, fsynced, read back and compared with what was written (``verify``:
    ``_read_back_problems``), then published under its final name and the directory fsynced. On any error the
    partial file is removed and the error re-raised.
    Raises EpisodeExistsError if the finished file exists, EpisodeFormatError if the episode is inconsistent.
    """
    directory = Path(directory)
    eid = episode.meta.episode_id
    if not eid or eid.startswith(".") or os.sep in eid or (os.altsep and os.altsep in eid):
        raise ValueError(f"episode id {eid!r} is not a usable file name")
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / f"{eid}.mcap"
    if final.exists():
        raise EpisodeExistsError(f"{final} already exists; a finished episode is never rewritten")
    if partial is None:
        partial = partial_path(directory, eid)
        try:
            os.close(os.open(partial, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            raise EpisodeExistsError(f"{partial} exists: another writer holds episode id {eid}") from None
    partial = Path(partial)
    if partial.name != f".{eid}.mcap.partial":
        raise ValueError(f"partial file {partial.name!r} does not belong to episode {eid!r}")
    try:
        problems = episode_problems(episode)
        if problems:
            raise EpisodeFormatError(f"episode {eid} cannot be written: {'; '.join(problems)}", problems)
        with open(partial, "wb") as f:
            written = _write_mcap(f, episode)
            f.flush()
            os.fsync(f.fileno())
        if verify:
            problems = _read_back_problems(partial, written)
            if problems:
                raise EpisodeFormatError(f"episode {eid} did not read back: {'; '.join(problems)}", problems)
        _publish(partial, final)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    fsync_path(directory)
    if partial.parent != directory and partial.parent.resolve() != directory.resolve():
        fsync_path(partial.parent)
    return final


# ------------------------------------------------------------------------------------------------ reading
def _check_ends(fh: Any, size: int) -> str | None:
    """Cheap structural checks before any parsing: MCAP magic at both ends (the trailing one follows the footer)."""
    if size == 0:
        return "empty file (a writer that never started?)"
    fh.seek(0)
    if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return "not an MCAP file (wrong magic bytes at the start)"
    fh.seek(max(0, size - len(MCAP_MAGIC)))
    if size < 2 * len(MCAP_MAGIC) or fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return "truncated: no MCAP footer at the end (was the writer killed?)"
    return None


def _meta_from_metadata(records: dict[str, dict[str, str]], problems: list[str]) -> tuple[EpisodeMeta | None, bool]:
    """Check the two rmdata metadata records: (meta or None, whether the file is of this schema version)."""
    for name in (META_NAME, SCHEMA_META_NAME):
        if name not in records:
            problems.append(f"no {name!r} metadata record: not an rmdata episode")
    if SCHEMA_META_NAME in records and records[SCHEMA_META_NAME].get("schema_version") != str(SCHEMA_VERSION):
        problems.append(f"schema version {records[SCHEMA_META_NAME].get('schema_version')!r}, but this rmdata "
                        f"reads version {SCHEMA_VERSION}")
        return None, False
    if META_NAME not in records:
        return None, True
    try:
        return EpisodeMeta.from_dict({k: json.loads(v) for k, v in records[META_NAME].items()}), True
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        problems.append(f"{META_NAME!r} metadata is malformed: {type(e).__name__}: {e}")
        return None, True


# The fatal problems of _scan: the file is not MCAP at all (as opposed to MCAP that breaks rmdata's layout).
_UNREADABLE = ("empty file", "not an MCAP file", "truncated", "cannot read", "corrupt MCAP")


def _scan(path: Path) -> tuple[fm.McapContent | None, str | None]:
    try:
        with open(path, "rb") as fh:
            bad = _check_ends(fh, os.fstat(fh.fileno()).st_size)
            if bad:
                return None, bad
            fh.seek(0)
            scan = fm.McapContent()
            # One linear pass with CRC checks: catches corruption anywhere, not only in the chunks we need.
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, McapSchema):
                    scan.schemas[rec.id] = rec
                elif isinstance(rec, McapChannel):
                    scan.channels[rec.id] = rec
                elif isinstance(rec, McapMessage):
                    scan.messages.append(rec)
                elif isinstance(rec, Metadata):
                    scan.metadata[rec.name] = dict(rec.metadata)
            return scan, None
    except OSError as e:
        return None, f"cannot read the file: {e}"
    except Exception as e:  # the mcap reader raises many types (McapError, EndOfFile, struct.error, ...)
        return None, f"corrupt MCAP data: {type(e).__name__}: {e}"


def _read(path: Path) -> tuple[Episode | None, list[str]]:
    """Parse and validate one file; returns the episode (None if unusable) and every problem found."""
    scan, fatal = _scan(path)
    if scan is None:
        return None, [fatal or "unreadable"]
    problems: list[str] = []
    meta, same_version = _meta_from_metadata(scan.metadata, problems)
    if not same_version:
        return None, problems  # another layout: checking it against this one would only add noise
    fm.check_channels(scan, problems)
    js = fm.decode_json(scan, problems)
    fm.check_rounds(scan, js, problems)
    users = js[USER]
    images = fm.decode_images(scan, users, problems)
    rounds = []
    dialogue: tuple[Message, ...] = ()
    folded: tuple[Message, ...] = ()
    try:
        for i in sorted(users):
            if all(i in js[t] for t in ROUND_TOPICS):
                msgs = {t: js[t][i][1] for t in ROUND_TOPICS}
                if i in js[HINT]:
                    msgs[HINT] = js[HINT][i][1]
                rounds.append(fm.round_from_json(msgs, images.get(i)))
        body = js[EPISODE][-1][1] if -1 in js[EPISODE] else {"dialogue": [], "folded": [], "meta": None}
        dialogue = tuple(Message.from_dict(d) for d in body["dialogue"])
        folded = tuple(Message.from_dict(d) for d in body["folded"])
        if meta is not None and body["meta"] is not None and \
                EpisodeMeta.from_dict(body["meta"]).to_dict() != meta.to_dict():
            problems.append(f"the meta in {EPISODE} differs from the {META_NAME!r} metadata record")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        problems.append(f"malformed record: {type(e).__name__}: {e}")
    if meta is not None and meta.n_rounds != len(users):
        problems.append(f"inconsistent round indices: meta.n_rounds is {meta.n_rounds}, the file has "
                        f"{len(users)} rounds")
    if problems or meta is None:
        return None, problems
    return Episode(meta=meta, rounds=tuple(rounds), dialogue=dialogue, folded=folded), []


def _format_error(path: Path, problems: list[str]) -> EpisodeFormatError:
    more = f" (+{len(problems) - 1} more problems)" if len(problems) > 1 else ""
    return EpisodeFormatError(f"{path.name}: not a valid rmdata episode: {problems[0]}{more}", problems)


def load_episode(path: Path | str) -> Episode:
    """Read one episode file back into the typed records, validating it completely.

    Raises EpisodeFormatError (message names the file, ``problems`` lists everything found) for a file that is
    not MCAP, is truncated, is not rmdata, has another schema version, is incomplete or is inconsistent.
    """
    path = Path(path)
    episode, problems = _read(path)
    if episode is None:
        raise _format_error(path, problems or ["unreadable"])
    return episode


def read_meta(path: Path | str) -> EpisodeMeta:
    """Only the metadata of an episode, from the MCAP summary (no message is decoded): for listings and ``info``.

    Checks the magic bytes, the footer, the rmdata metadata and that ``/rmdata/episode`` was written; the full
    validation is ``load_episode``'s.
    """
    return read_listing(path)[0]


def read_listing(path: Path | str) -> tuple[EpisodeMeta, dict[str, int]]:
    """``read_meta``'s metadata and the number of messages per topic (from the summary's statistics: the hints of
    an episode are its ``/rmdata/hint`` messages), for listings that show more than the metadata."""
    path = Path(path)
    problems: list[str] = []
    try:
        with open(path, "rb") as fh:
            bad = _check_ends(fh, os.fstat(fh.fileno()).st_size)
            if bad:
                raise _format_error(path, [bad])
            fh.seek(0)
            reader = make_reader(fh)
            summary = reader.get_summary()
            records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except OSError as e:
        raise _format_error(path, [f"cannot read the file: {e}"]) from e
    except EpisodeFormatError:
        raise
    except Exception as e:
        raise _format_error(path, [f"corrupt MCAP data: {type(e).__name__}: {e}"]) from e
    meta, _ = _meta_from_metadata(records, problems)
    counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
    ep_ids = [cid for cid, ch in (summary.channels.items() if summary else []) if ch.topic == EPISODE]
    if not ep_ids or sum(counts.get(c, 0) for c in ep_ids) != 1:
        problems.append(f"no {EPISODE} message: the episode is incomplete")
    if problems or meta is None:
        raise _format_error(path, problems or ["unreadable"])
    topics: dict[str, int] = {}
    for cid, ch in (summary.channels.items() if summary else []):
        topics[ch.topic] = topics.get(ch.topic, 0) + int(counts.get(cid, 0))
    return meta, topics


# ------------------------------------------------------------------------------------------------ directories
def episode_files(directory: Path, include_failed: bool = False) -> list[Path]:
    """Finished episode files in id order (hidden and ``.partial`` files excluded)."""
    directory = Path(directory)
    folders = [directory] + ([directory / FAILED_DIR] if include_failed else [])
    files = [p for f in folders if f.is_dir() for p in f.iterdir()
             if p.is_file() and p.suffix == ".mcap" and not p.name.startswith(".")]
    return sorted(files, key=_id_key)


def partial_files(directory: Path) -> list[Path]:
    """Leftover ``.partial`` files (a writer still running, or one that was killed)."""
    directory = Path(directory)
    return sorted(p for f in (directory, directory / FAILED_DIR) if f.is_dir() for p in f.iterdir()
                  if p.name.startswith(".") and p.name.endswith(".mcap.partial"))


def iter_episodes(directory: Path | str, include_failed: bool = False) -> Iterator[Episode]:
    """Yield the finished episodes of ``directory`` in id order; ``include_failed`` adds those in ``failed/``.

    Partial files are ignored. A finished file that does not load raises EpisodeFormatError (run validate first).
    """
    for path in episode_files(Path(directory), include_failed):
        yield load_episode(path)


def validate_path(path: Path | str) -> ValidationReport:
    """Validate one episode file, or every episode in a directory (and its ``failed/``); never raises for bad files.

    A directory with no episodes is a problem; partial leftovers are listed in ``ignored_partials``; in a directory
    each file's name must match its episode id, and an id may appear only once.
    """
    path = Path(path)
    report = ValidationReport()
    if path.is_dir():
        files = episode_files(path, include_failed=True)
        report.ignored_partials = [str(p) for p in partial_files(path)]
        if not files:
            report.problems.append((str(path), "no episode files (*.mcap) found"))
    elif path.exists():
        files = [path]
    else:
        report.problems.append((str(path), "no such file or directory"))
        return report
    seen: dict[str, Path] = {}
    for f in files:
        report.files_checked += 1
        episode, problems = _read(f)
        if episode is None and len(problems) == 1 and problems[0].startswith(_UNREADABLE):
            report.unreadable.append(str(f))
        if episode is not None and path.is_dir():
            eid = episode.meta.episode_id
            if f.stem != eid:
                problems.append(f"file name {f.name!r} does not match its episode id {eid!r}")
            if eid in seen:
                problems.append(f"episode id {eid!r} also in {seen[eid]}")
            seen.setdefault(eid, f)
        if episode is None or problems:
            report.problems.extend((str(f), p) for p in (problems or ["unreadable"]))
        else:
            report.valid += 1
    return report


def existing_seeds(directory: Path | str) -> set[tuple[str, int]]:
    """(task, seed) of every finished episode in ``directory`` and its ``failed/``, from metadata only: what a
    resumed collector must not run again. Unreadable files are skipped (``validate_path`` reports them)."""
    out: set[tuple[str, int]] = set()
    for f in episode_files(Path(directory), include_failed=True):
        try:
            meta = read_meta(f)
        except EpisodeFormatError:
            continue
        out.add((meta.task, int(meta.seed)))
    return out


def _teacher_label(teacher: dict) -> str:
    for key in ("name", "model", "kind"):
        if teacher.get(key):
            return str(teacher[key])
    return json.dumps(teacher, sort_keys=True) if teacher else "(none)"


def summarize(directory: Path | str) -> dict[str, Any]:
    """Counts for ``rmdata info``, from metadata only (fast): episodes, failed, partial leftovers, unreadable files,
    successes, total/mean rounds, per-task counts and per-teacher counts (finished and failed episodes)."""
    directory = Path(directory)
    metas: list[tuple[bool, EpisodeMeta]] = []
    unreadable: list[str] = []
    for f in episode_files(directory, include_failed=True):
        try:
            metas.append((f.parent != directory, read_meta(f)))
        except EpisodeFormatError as e:
            unreadable.append(str(e))
    done = [m for failed, m in metas if not failed]
    tasks: dict[str, dict[str, int]] = {}
    for failed, m in metas:
        t = tasks.setdefault(m.task, {"episodes": 0, "successes": 0, "failed": 0})
        t["failed" if failed else "episodes"] += 1
        t["successes"] += int(m.success and not failed)
    total_rounds = sum(m.n_rounds for m in done)
    return {
        "directory": str(directory), "episodes": len(done), "failed": len(metas) - len(done),
        "partial": len(partial_files(directory)), "unreadable": unreadable,
        "successes": sum(m.success for m in done), "total_rounds": total_rounds,
        "mean_rounds": total_rounds / len(done) if done else 0.0,
        "tasks": dict(sorted(tasks.items())),
        "teachers": dict(sorted(Counter(_teacher_label(m.teacher) for _, m in metas).items())),
    }
