"""The one protocol every VLM implements: ``await vlm.complete(messages) -> Completion``.

Messages hold text and images in the order the model should read them. An image part may
carry the marks drawn on it (where each label sits, in pixels of the image as given): real
providers ignore them; the simulated VLM reads them, as a stand-in for looking at the image.
"""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Awaitable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, TypeVar, runtime_checkable

from pivot_vlm.marks import Mark
from pivot_vlm.usage import Usage  # part of the protocol: every Completion carries one

T = TypeVar("T")

Role = Literal["system", "user", "assistant"]


@dataclass(frozen=True)
class TextPart:
    """A run of text in a message."""

    text: str


@dataclass(frozen=True)
class ImagePart:
    """An encoded image in a message.

    ``width``/``height`` are the encoded image's size; ``scale`` is encoded pixels per pixel
    of the image as given (1.0 unless it was downscaled). ``marks`` are in pixels of the image
    as given. ``view``, when set, is the part of the image as given that this image shows
    (x0, y0, x1, y1 in its pixels: a zoomed query's crop, upscaled by ``scale``), and
    ``source_size`` the size of the image as given; providers ignore both, like the marks.
    """

    data: bytes
    mime: str
    width: int
    height: int
    scale: float = 1.0
    marks: tuple[Mark, ...] = ()
    view: tuple[float, float, float, float] | None = None
    source_size: tuple[int, int] | None = None

    def base64(self) -> str:
        """The image as base64 text, as the HTTP APIs want it."""
        return base64.b64encode(self.data).decode("ascii")

    def data_url(self) -> str:
        """The image as a ``data:`` URL."""
        return f"data:{self.mime};base64,{self.base64()}"


Part = TextPart | ImagePart


@dataclass(frozen=True)
class Message:
    """One turn of a conversation: a role and its parts, in order."""

    role: Role
    parts: tuple[Part, ...]

    @property
    def text(self) -> str:
        """All text parts joined by blank lines."""
        return "\n\n".join(p.text for p in self.parts if isinstance(p, TextPart))

    @property
    def images(self) -> tuple[ImagePart, ...]:
        return tuple(p for p in self.parts if isinstance(p, ImagePart))


@dataclass(frozen=True)
class Completion:
    """A VLM's answer: its text, what it cost, and how long it took.

    ``finish_reason`` is the provider's own word for why the answer ended (``"length"``
    means it was cut off); ``cached`` is True when it came from a cache, unpaid.
    """

    text: str
    usage: Usage = field(default_factory=Usage)
    latency_s: float = 0.0
    model: str = ""
    finish_reason: str | None = None
    cached: bool = False


@runtime_checkable
class VLM(Protocol):
    """What the runner needs from a model.

    ``name`` identifies the model in traces and reports; ``simulated`` is True for anything
    that is not a real model, so output can always say so.
    """

    name: str
    simulated: bool

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion: ...


@runtime_checkable
class ImageLimited(Protocol):
    """A VLM that resizes images larger than ``max_image_side`` pixels itself (None: no
    limit). The runner draws on an image no larger, so the marks' pixel mapping stays exact."""

    max_image_side: int | None


@runtime_checkable
class Closeable(Protocol):
    """A VLM holding connections: ``aclose`` releases those of the running event loop; the
    VLM stays usable (a later call opens new ones). Whoever ends a loop closes them first."""

    async def aclose(self) -> None: ...


def max_image_side(vlm: VLM) -> int | None:
    """The longest image side ``vlm`` accepts without resizing it itself (None: no limit)."""
    side = vlm.max_image_side if isinstance(vlm, ImageLimited) else None
    return int(side) if side else None


async def aclose(vlm: object) -> None:
    """Close ``vlm``'s connections of the running loop, if it holds any (:class:`Closeable`)."""
    if isinstance(vlm, Closeable):
        await vlm.aclose()


async def closing(work: Awaitable[T], *vlms: object) -> T:
    """``await work``, then close ``vlms``' connections in the same loop, also on failure:
    what a synchronous wrapper that owns its event loop does before the loop ends."""
    try:
        return await work
    finally:
        for vlm in vlms:
            await aclose(vlm)


def sent_side(max_side: int | None, vlm: VLM) -> int | None:
    """The longest side of the image to send: the smaller of ``max_side`` and the VLM's limit."""
    limits = [m for m in (max_side, max_image_side(vlm)) if m is not None]
    return min(limits) if limits else None


def request_fingerprint(messages: Sequence[Message]) -> str:
    """A SHA-256 of a request's roles, texts and image bytes (keys replays and caches)."""
    h = hashlib.sha256()
    for m in messages:
        h.update(b"\x00role:" + m.role.encode())
        for p in m.parts:
            if isinstance(p, TextPart):
                h.update(b"\x00text:" + p.text.encode())
            else:
                h.update(b"\x00image:" + p.mime.encode() + b":" + p.data)
    return h.hexdigest()
