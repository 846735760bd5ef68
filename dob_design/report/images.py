"""The report's figures as image files: each figure drawn once, in one format that both
documents embed (the HTML as a ``data:`` URI, the PDF through typst), and the charts drawn from
the certificate kept by content for the life of the process.

SVG is the format (vector: sharp on screen and in print, text drawn as paths so it looks the
same everywhere, no font needed) unless the figure is heavy (a colour mesh, many markers), then
PNG at :data:`PNG_DPI`. Drawing one format instead of a PNG for the HTML and an SVG for the PDF
halves the cost of the figures, which are most of the cost of a report.
"""

from __future__ import annotations

import base64
import io
import json
import re

from ..rigorous.compiled import memo

__all__ = ["PNG_DPI", "SVG_MAX_BYTES", "figure_image", "chart_image", "chart_input",
           "data_uri", "html_width"]

PNG_DPI = 150
SVG_MAX_BYTES = 600_000
#: A colour mesh with more cells than this is drawn as PNG straight away (as SVG it would be
#: heavier than SVG_MAX_BYTES: about 150 bytes a cell).
MESH_CELLS_MAX = 4000

#: matplotlib's SVG metadata names its web site and the Dublin Core vocabularies: dropped, and
#: the document type line with its address too, so the image holds no address but the XML
#: namespace names (identifiers a viewer never fetches).
_SVG_METADATA = {"Date": None, "Creator": None, "Format": None, "Type": None}
_DOCTYPE = re.compile(rb"<!DOCTYPE[^>]*>\s*")
#: The only "://" an SVG of the report holds: the namespace names of SVG and XLink.
SVG_NAMESPACES = ('xmlns="http://www.w3.org/2000/svg"', 'xmlns:xlink="http://www.w3.org/1999/xlink"')


def _meshes_heavy(fig) -> bool:
    from matplotlib.collections import QuadMesh
    from matplotlib.image import AxesImage

    for ax in fig.axes:
        for artist in ax.get_children():
            if isinstance(artist, AxesImage):
                return True
            if isinstance(artist, QuadMesh):
                rows, cols = artist.get_coordinates().shape[:2]
                if (rows - 1) * (cols - 1) > MESH_CELLS_MAX:
                    return True
    return False


def _png(fig) -> bytes:
    buf = io.BytesIO()
    # Software=None drops matplotlib's default PNG metadata, which names its web site.
    fig.savefig(buf, format="png", dpi=PNG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _svg(fig) -> bytes:
    import matplotlib

    buf = io.BytesIO()
    # a fixed salt: the element ids, hence the bytes, are the same at every rendering
    with matplotlib.rc_context({"svg.hashsalt": "dob-design report"}):
        fig.savefig(buf, format="svg", metadata=_SVG_METADATA)
    return _DOCTYPE.sub(b"", buf.getvalue(), count=1)


def figure_image(fig) -> tuple[str, bytes]:
    """``("svg", bytes)``, or ``("png", bytes)`` when the SVG would be heavy (a colour mesh of
    more than :data:`MESH_CELLS_MAX` cells, or an SVG above :data:`SVG_MAX_BYTES`)."""
    if _meshes_heavy(fig):
        return "png", _png(fig)
    svg = _svg(fig)
    if len(svg) <= SVG_MAX_BYTES:
        return "svg", svg
    # the layout the SVG was drawn with serves the PNG too: constrained layout is most of the
    # cost of a save (every tick label measured), and it is the same layout
    engine = fig.get_layout_engine()
    fig.set_layout_engine("none")
    try:
        return "png", _png(fig)
    finally:
        fig.set_layout_engine(engine)


def data_uri(kind: str, data: bytes) -> str:
    mime = {"svg": "image/svg+xml", "png": "image/png"}[kind]
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def html_width(fig) -> int:
    """The width in CSS pixels the HTML shows a figure at: its width at :data:`PNG_DPI`, the
    size of the PNG it was once shown as (an SVG's own size is 72 dpi, two thirds of it)."""
    return round(fig.get_figwidth() * PNG_DPI)


# --------------------------------------------------------------------- the certificate's charts
def _titles(cert: dict) -> dict:
    return {name: {"title": (t or {}).get("title")}
            for name, t in (cert.get("theorems") or {}).items()}


def chart_input(kind: str, cert: dict) -> dict:
    """The parts of ``cert`` the chart ``kind`` reads, as a certificate of its own: the chart
    is drawn from this alone, so equal inputs give the same chart (the key of
    :func:`chart_image`)."""
    validation = cert.get("validation") or {}
    if kind == "eps_mu":
        return {"theorems": cert.get("theorems"), "design": cert.get("design"),
                "eps": cert.get("eps"), "status": cert.get("status"),
                "mu_query": cert.get("mu_query"), "gamma": cert.get("gamma"),
                "reproducibility": {"max_bandwidth":
                                    (cert.get("reproducibility") or {}).get("max_bandwidth")},
                "validation": {"simulated_limit": validation.get("simulated_limit")}}
    if kind in ("envelope", "runs"):
        part = "envelope" if kind == "envelope" else "runs_detail"
        return {"theorems": _titles(cert), "eps": cert.get("eps"),
                "validation": {part: validation.get(part),
                               "against_certificates": validation.get("against_certificates")}}
    if kind == "falsification":
        return {"campaign": validation.get("campaign")}
    raise ValueError(f"no chart {kind!r}")


def _plain(value):
    if hasattr(value, "tolist"):  # numpy scalars and arrays in a certificate as returned
        return value.tolist()
    raise TypeError(f"{type(value).__name__} in a certificate")


def _draw(kind: str, data: dict):
    from . import charts

    if kind == "eps_mu":
        return charts.eps_mu_chart(data)
    if kind == "envelope":
        return charts.envelope_chart(data)
    if kind == "runs":
        return charts.runs_chart(data)
    from ..figures import falsification_histogram

    return falsification_histogram(data["campaign"])


#: the certificate's charts drawn in this process, by kind and :func:`chart_input`
_CHARTS: dict = {}


def _chart_image(kind: str, data: dict):
    fig = _draw(kind, data)
    if fig is None:
        return None
    return (*figure_image(fig), html_width(fig))


def chart_image(kind: str, cert: dict):
    """The chart ``kind`` of ``cert`` (eps_mu, envelope, runs, falsification) as
    ``(format, bytes, html width)``, or None when the certificate has no data for it; drawn
    from :func:`chart_input` once per process and content (renderings of the same
    certificate, or of certificates that differ elsewhere, share it)."""
    key = json.dumps(chart_input(kind, cert), default=_plain)
    return memo(_CHARTS, (kind, key), lambda: _chart_image(kind, json.loads(key)), 16)
