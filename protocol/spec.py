"""The catalogue rendered as text: the table ``suitlink spec`` prints and the field tables of
docs/protocol.md (a test checks that the document carries exactly these tables)."""

from __future__ import annotations

from .catalogue import MESSAGES, Field, Message, MsgType, Record
from .payload import _item_struct, fixed_size

__all__ = ["field_table", "markdown_messages", "message_table", "record_table"]


def _rows(fields: tuple[Field, ...], start: int = 0) -> tuple[list[str], int | None]:
    rows = []
    offset: int | None = start
    for f in fields:
        where = str(offset) if offset is not None else "…"
        rows.append(
            f"| {where} | `{f.name}` | {f.type_name} | {f.unit or '–'} | {f.range_text} | "
            f"{f.doc or '–'} |"
        )
        if offset is not None:
            if f.prefixed or f.text or f.record is not None:
                offset = None
            else:
                offset += _item_struct(f).size
    return rows, offset


_HEAD = ["| offset | field | type | unit | range | meaning |", "|---|---|---|---|---|---|"]


def field_table(cls: type[Message]) -> str:
    """The markdown table of one message's payload."""
    if not cls.FIELDS:
        return "_No payload._"
    if cls.TYPE in (MsgType.RAW_FRAME, MsgType.ORIENTATION_FRAME):
        mask, *entry = cls.FIELDS
        rows, _ = _rows((mask,))
        entry_rows, _ = _rows(tuple(entry))
        size = sum(_item_struct(f).size for f in entry)
        entry_rows = [r.replace("| ", "| 4 + 19·k + " if size == 19 else "| 4 + 17·k + ", 1)
                      for r in entry_rows]
        return "\n".join([*_HEAD, *rows, *entry_rows])
    rows, _ = _rows(cls.FIELDS)
    return "\n".join([*_HEAD, *rows])


def record_table(rec: type[Record]) -> str:
    rows, _ = _rows(rec.FIELDS)
    return "\n".join([*_HEAD, *rows])


def message_table() -> str:
    """One line per message: id, name, direction, payload size, reply."""
    lines = [
        f"{'id':<5} {'message':<22} {'direction':<15} {'payload':<10} reply",
        "-" * 78,
    ]
    for t, cls in sorted(MESSAGES.items()):
        size = fixed_size(cls)
        if cls.TYPE is MsgType.RAW_FRAME:
            size_text = "4+19k"
        elif cls.TYPE is MsgType.ORIENTATION_FRAME:
            size_text = "4+17k"
        else:
            size_text = f"{size}" if size is not None else "variable"
        direction = cls.DIRECTION.name.lower().replace("_", " ").replace("host to device",
                                                                         "host → device")
        direction = direction.replace("device to host", "device → host")
        lines.append(f"0x{t:02X}  {MsgType(t).name:<22} {direction:<15} {size_text:<10} "
                     f"{cls.REPLY or '–'}")
    return "\n".join(lines)


def markdown_messages() -> str:
    """The "Messages" section of docs/protocol.md: one heading and table per message."""
    from .catalogue import SensorStatus

    parts = []
    for t, cls in sorted(MESSAGES.items()):
        parts.append(f"### 0x{t:02X} {MsgType(t).name}\n")
        parts.append(f"{cls.DIRECTION.name.replace('_', ' ').lower()}; reply: {cls.REPLY or 'none'}."
                     f" {cls.DOC}\n")
        parts.append(field_table(cls) + "\n")
        if cls.TYPE is MsgType.STATUS:
            parts.append("`SensorStatus` record (9 bytes):\n")
            parts.append(record_table(SensorStatus) + "\n")
    return "\n".join(parts)


if __name__ == "__main__":
    print(markdown_messages())
