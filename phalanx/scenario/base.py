"""The Struct every scenario table derives from (unknown fields forbidden, frozen), and the
small types the tables share."""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta

Vec2 = tuple[float, float]
Positive = Annotated[float, Meta(gt=0)]


class Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass
