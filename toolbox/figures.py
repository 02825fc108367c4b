"""The figure conventions every figure of the toolbox keeps, and writing figures to files.

Conventions (checked by tests on every figure of every shipped report):
- one unit per axis: torque [N m] and steering [deg] on separate axes, v [m/s] and omega [rad/s]
  too; angles in degrees at the edge (figures), radians inside;
- every text inside the figure and no two texts overlapping: ``finish`` lays a figure out once
  (one tight-layout pass, then fixed), ``text_problems`` audits a drawn figure;
- colours by role, the same in every panel: a wheel or a controller keeps its colour, the kind of
  signal changes the line style (true solid, measured thin, reference dotted).

Everything is drawn on ``matplotlib.figure.Figure`` (no pyplot state). The ground floor of the
package: it imports only ``toolbox.errors`` and ``toolbox.outputs``.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def new_figure(width: float = 7.0, height: float = 4.0) -> Figure:
    """A figure without a layout engine: ``finish`` lays it out once, after it is drawn on."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height))


def finish(fig: Figure) -> Figure:
    """Lay ``fig`` out once so that every label, title and legend lies inside it, then freeze.

    One tight-layout pass measures every text (constrained layout would measure them again at
    every draw, a third of the drawing time). The minor ticks of log axes are dropped first: a
    Bode plot over ten decades carries some 70 per axis, half of its drawing time (the decade
    ticks and the grid stay). Safe to call twice.
    """
    import warnings

    from matplotlib.ticker import NullLocator

    if getattr(fig, "_toolbox_finished", False):
        return fig
    for ax in fig.axes:
        for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
            if scale == "log":
                axis.set_minor_locator(NullLocator())
    fig.set_layout_engine("none")
    renderer = _agg_canvas(fig).get_renderer()
    top = 1.0
    title = fig._suptitle
    if title is not None and title.get_text():
        # keep the suptitle's band free (tight layout alone lets a panel title touch it)
        box = title.get_window_extent(renderer)
        top = 1.0 - (box.height + 8.0) / fig.bbox.height
        title.set_y(1.0 - 4.0 / fig.bbox.height)
        title.set_verticalalignment("top")
    bottom = 0.0
    for figure_legend in fig.legends:  # a legend below the panels: keep its band free
        box = figure_legend.get_window_extent(renderer)
        bottom = max(bottom, (box.height + 16.0) / fig.bbox.height)
    for attempt in range(4):
        # two passes at least: a moved axes may get other tick labels (one character wider),
        # and a fixed-aspect axes changes its limits or box when the aspect is applied
        for ax in fig.axes:
            ax.apply_aspect()
        with warnings.catch_warnings():
            # axes that tight layout cannot place (e.g. added by hand) stay where they are
            warnings.simplefilter("ignore", UserWarning)
            fig.tight_layout(pad=1.0, h_pad=0.8, w_pad=1.0, rect=(0.0, bottom, 1.0, top))
        if attempt == 0:
            continue
        wrapped = _wrap_titles(fig, renderer)
        lifted = False
        if fig.legends:
            # measure, and lift the panels if they reach into the legend's band
            lowest = min(ax.get_tightbbox(renderer).y0 for ax in fig.axes if ax.get_visible())
            band = max(lg.get_window_extent(renderer).y1 for lg in fig.legends)
            if lowest < band + 4.0:
                bottom += (band + 8.0 - lowest) / fig.bbox.height
                lifted = True
        if not (wrapped or lifted):
            break
    fig._toolbox_finished = True
    return fig


def _agg_canvas(fig: Figure):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)


def render_png(fig: Figure, dpi: int = 90) -> tuple[bytes, list[str]]:
    """(PNG bytes, ``text_problems``) from one draw of ``fig`` at ``dpi``."""
    from PIL import Image

    fig.set_dpi(dpi)
    canvas = _agg_canvas(fig)
    canvas.draw()
    problems = _problems(fig, canvas.get_renderer())
    width, height = canvas.get_width_height(physical=True)
    image = Image.frombuffer("RGBA", (width, height), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    buf = io.BytesIO()
    # zlib level 3: a tenth larger than the default 6, and a fifth of the encoding time
    image.save(buf, format="png", compress_level=3)
    return buf.getvalue(), problems


def _wrap_titles(fig: Figure, renderer) -> bool:
    """Break axes titles and the suptitle that are wider than the figure (or than their axes
    and its margins) into lines; whether any was."""
    import textwrap

    changed = False
    items = [(fig._suptitle, 1.0)] if fig._suptitle is not None else []
    for ax in fig.axes:
        box = ax.get_position()
        centre = (box.x0 + box.x1) / 2
        # a title is centred on its axes: it may reach as far as the nearer figure edge
        items.append((ax.title, min(1.0, box.width + 0.1, 2 * centre, 2 * (1 - centre))))
    for text, share in items:
        if not text.get_text():
            continue
        width = text.get_window_extent(renderer).width
        room = 0.96 * share * fig.bbox.width
        if width > room:
            longest = max(len(line) for line in text.get_text().split("\n"))
            chars = max(20, int(longest * room / width) - 2)
            text.set_text(textwrap.fill(text.get_text().replace("\n", " "), chars))
            changed = True
    return changed


def png_bytes(fig: Figure, dpi: int = 90) -> bytes:
    return render_png(fig, dpi)[0]


def _text_boxes(fig: Figure, renderer) -> list[tuple[str, str, Any, Any]]:
    """(kind, what, bbox, owner axes) of every drawn text block of ``fig``."""
    boxes: list[tuple[str, str, Any, Any]] = []

    def add(kind: str, what: str, artist, owner) -> None:
        if artist is None or not artist.get_visible():
            return
        if hasattr(artist, "get_text") and not artist.get_text().strip():
            return
        bbox = artist.get_window_extent(renderer)
        if bbox.width > 0 and bbox.height > 0:
            boxes.append((kind, what, bbox, owner))

    for ax in fig.axes:
        if not ax.get_visible():
            continue
        name = ax.get_title() or ax.get_ylabel() or f"axes {fig.axes.index(ax)}"
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if axis.get_visible():
                bbox = axis.get_tightbbox(renderer)
                if bbox is not None and bbox.width > 0 and bbox.height > 0:
                    boxes.append(("axis", f"{which} axis of '{name}'", bbox, ax))
        for title in (ax.title, ax._left_title, ax._right_title):
            add("title", f"title '{title.get_text()}'", title, ax)
        for text in ax.texts:
            add("annotation", f"text '{text.get_text()}'", text, ax)
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            boxes.append(("legend", f"legend of '{name}'", legend.get_window_extent(renderer),
                          ax))
    for text in fig.texts:
        if text is not fig._suptitle:
            add("annotation", f"text '{text.get_text()}'", text, None)
    add("title", "suptitle", fig._suptitle, None)
    for legend in fig.legends:
        boxes.append(("legend", "figure legend", legend.get_window_extent(renderer), None))
    return boxes


def text_problems(fig: Figure, tolerance_px: float = 1.0) -> list[str]:
    """Texts cut by the figure's edge, and text blocks on top of one another (empty: none).

    Drawn once without output; then every tick-label block, axis label, title, annotation and
    legend is measured. Two blocks of the same axes' x and y axes may share the corner; any other
    overlap (annotation on annotation, legend on a title, a title on the axis above) counts.
    """
    canvas = _agg_canvas(fig)
    fig.draw_without_rendering()
    return _problems(fig, canvas.get_renderer(), tolerance_px)


def _problems(fig: Figure, renderer, tolerance_px: float = 1.0) -> list[str]:
    frame = fig.bbox
    boxes = _text_boxes(fig, renderer)
    problems = []
    for kind, what, bbox, _ in boxes:
        cut = max(frame.x0 - bbox.x0, bbox.x1 - frame.x1, frame.y0 - bbox.y0, bbox.y1 - frame.y1)
        if cut > tolerance_px:
            problems.append(f"clipped: {kind} {what} extends {cut:.0f} px beyond the figure")
    for i, (kind_a, what_a, a, owner_a) in enumerate(boxes):
        for kind_b, what_b, b, owner_b in boxes[i + 1:]:
            if kind_a == kind_b == "axis" and owner_a is owner_b:
                continue
            w = min(a.x1, b.x1) - max(a.x0, b.x0)
            h = min(a.y1, b.y1) - max(a.y0, b.y0)
            if w > tolerance_px and h > tolerance_px:
                problems.append(f"overlap: {kind_a} {what_a} and {kind_b} {what_b} "
                                f"({w:.0f} x {h:.0f} px)")
    return problems


def legend(ax: Axes, outside: bool | None = None) -> None:
    """A legend with no duplicate entries; outside the axes (right) when it has many entries."""
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, Any] = {}
    for h, lb in zip(handles, labels, strict=True):
        if lb and not lb.startswith("_"):
            seen.setdefault(lb, h)
    if not seen:
        return
    if outside is None:
        outside = len(seen) > 3
    if outside:
        ax.legend(seen.values(), seen.keys(), loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  fontsize="small", borderaxespad=0.0)
    else:
        ax.legend(seen.values(), seen.keys(), loc="best", fontsize="small")


def figure_writer(fig: Figure, path) -> Any:
    """A writer of ``fig`` as PNG or SVG (by the suffix of ``path``) for ``outputs.write_all``
    and ``outputs.atomic_write``."""
    from pathlib import Path

    from toolbox.errors import ToolboxError

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("png", "svg"):
        raise ToolboxError(f"{path}: plot files must end in .png or .svg")
    return lambda tmp: fig.savefig(tmp, format=fmt, dpi=110)


def save_figure(fig: Figure, path) -> None:
    """Write a figure as PNG or SVG (by suffix), atomically."""
    from toolbox.outputs import atomic_write

    atomic_write(path, figure_writer(fig, path))
