"""Tiles into one picture: a coloured border and label band per tile, a title on top (Pillow).

    framed = label_tile(image, text="#3  held 6/6", colour="#1a9850")   # (h', w', 3)
    sheet = sheet_of([framed, ...], columns=4, title="dgtr on proc-mug-101")
"""
from __future__ import annotations

import functools

import numpy as np

from bench.render.painters import hex_rgb

__all__ = ["label_tile", "sheet_of", "font"]

_WHITE = (255, 255, 255)


@functools.cache
def _font_path() -> str:
    from matplotlib import font_manager

    return font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans"))


def font(px: int):
    """DejaVu Sans (matplotlib's, it has the minus sign) at ``px`` pixels."""
    from PIL import ImageFont

    return ImageFont.truetype(_font_path(), max(6, int(px)))


def _fit(draw, text: str, width: int, px: int):
    f = font(px)
    while px > 6 and draw.textlength(text, font=f) > width:
        px -= 1
        f = font(px)
    return f


def label_tile(image: np.ndarray, *, text: str, colour: str, border: int | None = None) -> np.ndarray:
    """``image (S, S, 3)`` uint8 framed in ``colour`` with ``text`` on a band of that
    colour below it -> ``(S + 2 b + band, S + 2 b, 3)`` uint8."""
    from PIL import Image, ImageDraw

    h, w = image.shape[:2]
    b = border if border is not None else max(2, w // 40)
    band = max(12, w // 9)
    rgb = hex_rgb(colour)
    out = Image.new("RGB", (w + 2 * b, h + 2 * b + band), rgb)
    out.paste(Image.fromarray(np.ascontiguousarray(image)), (b, b))
    d = ImageDraw.Draw(out)
    f = _fit(d, text, w, int(band * 0.72))
    d.text(((w + 2 * b) / 2, h + 2 * b + band / 2 - 1), text, fill=_WHITE, font=f, anchor="mm")
    return np.asarray(out)


def sheet_of(tiles: list[np.ndarray], *, columns: int, title: str = "", gap: int = 4,
             background=(255, 255, 255)) -> np.ndarray:
    """Equal-size ``tiles (h, w, 3)`` in rows of ``columns`` under ``title`` -> ``(H, W, 3)`` uint8."""
    from PIL import Image, ImageDraw

    if not tiles:
        raise ValueError("tiles: expected at least one tile")
    h, w = tiles[0].shape[:2]
    cols = max(1, min(columns, len(tiles)))
    rows = -(-len(tiles) // cols)
    head = max(14, w // 8) if title else 0
    W, H = cols * w + (cols + 1) * gap, head + rows * h + (rows + 1) * gap
    out = Image.new("RGB", (W, H), background)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        out.paste(Image.fromarray(np.ascontiguousarray(t)), (gap + c * (w + gap), head + gap + r * (h + gap)))
    if title:
        d = ImageDraw.Draw(out)
        d.text((W / 2, head / 2 + gap / 2), title, fill=(0, 0, 0), font=_fit(d, title, W - 2 * gap, int(head * 0.7)),
               anchor="mm")
    return np.asarray(out)
