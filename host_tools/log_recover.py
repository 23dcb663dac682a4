"""Recover a crash-cut tailright log into a valid MCAP file (`tailright review --recover OUT`).

Why: a log cut by a SIGKILL or a power cut has no summary and no footer. The project's reader
(onboard.records.logger.read_log) walks it record by record, but a plain MCAP reader (the `mcap`
library's make_reader, Foxglove) seeks the summary first and recovers little. Recovery copies every
record that reads intact (chunk CRCs checked: a cut or damaged chunk ends the copy) into a new
file with the same schemas, channels, messages (log and publish times, sequence numbers) and
metadata, adds a "recovered" metadata record (source, messages, why the source ended) and
writes the summary and footer, so any MCAP reader reads it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from onboard.common.regular_file import open_regular


class RecoverError(Exception):
    """Nothing to recover (not an MCAP log), or the output cannot be written."""


@dataclass(frozen=True)
class Recovered:
    source: Path
    output: Path
    messages: int
    last_log_time_ns: int | None
    complete_source: bool      # the source had its footer (nothing was cut)
    reason: str                # why the copy ended ("" if the source was complete)


def recover(source: str | os.PathLike[str], output: str | os.PathLike[str]) -> Recovered:
    """Copy the intact records of `source` into a new MCAP file `output` (which must not exist)."""
    src, dst = Path(source), Path(output)
    try:
        with os.fdopen(open_regular(src), "rb") as f_in, open(dst, "xb") as f_out:
            return _copy(src, dst, f_in, f_out)
    except FileExistsError:
        raise RecoverError(f"{dst}: exists (allowed: a new file)") from None
    except OSError as exc:
        raise RecoverError(f"cannot recover {src} into {dst}: {exc.strerror or exc}") from None


def _copy(src: Path, dst: Path, f_in, f_out) -> Recovered:
    records = iter(StreamReader(f_in, skip_magic=False, validate_crcs=True).records)
    try:
        header = next(records)
    except Exception:  # noqa: BLE001 - the mcap library raises its own types on a non-MCAP file
        header = None
    if not isinstance(header, Header):
        f_out.close()
        dst.unlink()
        raise RecoverError(f"{src}: not an MCAP log (no MCAP header): nothing to recover")
    writer = Writer(f_out, compression=CompressionType.ZSTD)
    writer.start(profile=header.profile, library=header.library)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages, last_t, complete, reason = 0, None, False, ""
    try:
        for record in records:
            if isinstance(record, Schema):
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                              schemas.get(record.schema_id, 0), record.metadata)
            elif isinstance(record, Message) and record.channel_id in channels:
                writer.add_message(channels[record.channel_id], record.log_time, record.data, record.publish_time,
                                   record.sequence)
                messages += 1
                last_t = record.log_time if last_t is None else max(last_t, record.log_time)
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Footer):
                complete = True
    except Exception as exc:  # noqa: BLE001 - a cut lands anywhere; any library's error ends the copy
        reason = f"{type(exc).__name__}: {exc}"
    if not complete and not reason:
        reason = "no footer (cut off)"
    writer.add_metadata("recovered", {"source": str(src), "messages": str(messages),
                                      "source_complete": str(complete), "reason": reason})
    writer.finish()
    return Recovered(src, dst, messages, last_t, complete, reason)
