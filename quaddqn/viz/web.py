"""The 3D replay page: one self-contained HTML file that opens in any browser, offline.

``quaddqn replay ... --out FILE.html`` and ``quaddqn arena show ... --out FILE.html`` write it.
The page is the template ``assets/viewer.html`` with, inlined:

- three.js and its OrbitControls (``assets/three/``, pinned at :data:`THREE_VERSION`, MIT), as
  ``data:`` URLs of an import map, so that the viewer's ``import ... from "three"`` fetches
  nothing;
- the viewer itself (``assets/viewer.js``, a module script);
- the document to show (:mod:`quaddqn.viz.webdata`) as JSON.

Nothing on the page names a network address: no script, style or font is fetched.
"""

from __future__ import annotations

import base64
import json
import re
from functools import cache
from importlib import resources
from pathlib import Path

from quaddqn.errors import QuaddqnError
from quaddqn.files import write_text
from quaddqn.recording import Recording
from quaddqn.viz import webdata

#: The vendored three.js release (``assets/three/VERSION.md`` records it and its checksums).
THREE_VERSION = "0.170.0"
HTML_SUFFIXES = (".html", ".htm")
#: The template's slots, each filled once.
SLOTS = ("__QUADDQN_TITLE__", "__QUADDQN_IMPORTMAP__", "__QUADDQN_DATA__", "__QUADDQN_VIEWER__")


def is_html(path: Path) -> bool:
    """Whether ``path`` names an HTML page (``.html`` or ``.htm``)."""
    return Path(path).suffix.lower() in HTML_SUFFIXES


@cache
def asset(name: str) -> str:
    """The text of ``quaddqn/viz/assets/NAME`` (installed with the package)."""
    return resources.files("quaddqn.viz").joinpath("assets", *name.split("/")).read_text("utf-8")


def _data_url(source: str) -> str:
    return "data:text/javascript;base64," + base64.b64encode(source.encode("utf-8")).decode()


def import_map() -> str:
    """The page's import map: ``three`` and its OrbitControls as ``data:`` URLs."""
    return json.dumps(
        {
            "imports": {
                "three": _data_url(asset("three/three.module.min.js")),
                "three/addons/controls/OrbitControls.js": _data_url(
                    asset("three/OrbitControls.js")
                ),
            }
        }
    )


def _json_in_script(text: str) -> str:
    """JSON text that cannot end (or comment out) the ``<script>`` element it sits in: every
    ``<`` written as the JSON escape ``\\u003c``, which parses back to the same value."""
    return text.replace("<", "\\u003c")


def _module_in_script(source: str, name: str) -> str:
    """A module's source, checked to hold nothing that ends an inline ``<script>``."""
    lowered = source.lower()
    if "</script" in lowered or "<!--" in lowered:
        raise RuntimeError(f"{name}: cannot be inlined (it holds </script or <!--)")
    return source


def _html_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def page(document: dict, title: str) -> str:
    """The whole HTML page showing ``document`` (an :mod:`~quaddqn.viz.webdata` document)."""
    data = json.dumps(document, separators=(",", ":"), allow_nan=False)
    fills = {
        "__QUADDQN_TITLE__": _html_escape(title),
        "__QUADDQN_IMPORTMAP__": _json_in_script(import_map()),
        "__QUADDQN_DATA__": _json_in_script(data),
        "__QUADDQN_VIEWER__": _module_in_script(asset("viewer.js"), "viewer.js"),
    }
    parts = re.split("(" + "|".join(SLOTS) + ")", asset("viewer.html"))
    found = parts[1::2]
    if sorted(found) != sorted(SLOTS):
        raise RuntimeError(f"viewer.html: slots {found}, expected each of {SLOTS} once")
    return "".join(fills.get(part, part) if i % 2 else part for i, part in enumerate(parts))


def page_document(text: str) -> dict:
    """The document embedded in a page written by :func:`page` (for tests and tools)."""
    start_tag = '<script type="application/json" id="quaddqn-data">'
    start = text.index(start_tag) + len(start_tag)
    end = text.index("</script>", start)
    return json.loads(text[start:end])


def _check_out(out: Path) -> Path:
    out = Path(out)
    if not is_html(out):
        raise QuaddqnError(f"{out}: --out: must end in .html")
    return out


def write_replay_page(
    recording: Recording, out: Path, action_labels: list[str] | None = None
) -> int:
    """Write the replay page of ``recording`` to ``out``; returns its size in bytes."""
    out = _check_out(out)
    if len(recording) == 0:
        raise QuaddqnError(f"{out}: the recording has no steps")
    document = webdata.episode_doc(recording, action_labels)
    title = f"quaddqn replay: zone {recording.zone or '?'}, {len(recording)} steps"
    if recording.end_reason:
        title += f", {recording.end_reason}"
    return _write(out, page(document, title))


def write_arena_page(arena, zones: list[str], out: Path) -> int:
    """Write the page of ``zones`` of ``arena`` to ``out``; returns its size in bytes."""
    out = _check_out(out)
    title = f"quaddqn arena: {arena.name}" + (f" zone {zones[0]}" if len(zones) == 1 else "")
    return _write(out, page(webdata.arena_doc(arena, zones), title))


def _write(out: Path, text: str) -> int:
    write_text(out, text)
    return len(text.encode("utf-8"))
