"""The campaign report: section 8's checklist rendered as self-contained HTML and Markdown (Jinja2).

Rendering only: the checklist dict comes from :func:`replay.fleet.checklist.build_checklist`.
Links point at the per-run audit reports (``reports/<run id>/report.html``) beside the report.
"""

from __future__ import annotations

from pathlib import Path

import jinja2

_LOADER = jinja2.PackageLoader("replay.fleet", "templates")
_ENV = jinja2.Environment(
    loader=_LOADER, autoescape=False, undefined=jinja2.StrictUndefined, keep_trailing_newline=True
)
_HTML_ENV = jinja2.Environment(loader=_LOADER, autoescape=True, undefined=jinja2.StrictUndefined)


def _links(runs, out: Path) -> dict[str, str]:
    links = {}
    for r in runs.itertuples():
        if isinstance(getattr(r, "reports", None), str):
            html = Path(r.reports) / "report.html"
            try:
                links[r.run_id] = str(html.resolve().relative_to(out.resolve()))
            except ValueError:
                links[r.run_id] = html.resolve().as_uri()
    return links


def render_campaign(checklist: dict, runs, out: Path) -> tuple[str, str]:
    """(HTML, Markdown) of the checklist, links relative to ``out`` (the report's folder)."""
    links = _links(runs, out)
    rows = runs.sort_values("run_id").to_dict(orient="records") if len(runs) else []
    for r in rows:
        for k in ("n_total", "n_false", "missed_faults"):
            v = r.get(k)
            r[k] = "" if v is None or v != v else int(v)
        r["error"] = r.get("error") if isinstance(r.get("error"), str) else None
    html = _HTML_ENV.get_template("campaign.html.j2").render(c=checklist, runs=rows, links=links)
    md = _ENV.get_template("campaign.md.j2").render(c=checklist, links=links)
    return html, md


def write_campaign(checklist: dict, runs, out: Path) -> list[Path]:
    import json

    html, md = render_campaign(checklist, runs, out)
    paths = [out / "campaign.html", out / "campaign.md", out / "checklist.json"]
    paths[0].write_text(html, "utf-8")
    paths[1].write_text(md, "utf-8")
    paths[2].write_text(json.dumps(checklist, indent=2, default=str) + "\n", "utf-8")
    return paths
