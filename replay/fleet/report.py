"""The campaign report: section 8's checklist rendered as self-contained HTML and Markdown (Jinja2).

Rendering only: the checklist dict comes from :func:`replay.fleet.checklist.build_checklist`.
Links point at the per-run audit reports (``reports/<run id>/report.html``) beside the report.
"""

from __future__ import annotations

from pathlib import Path

import jinja2

_HTML = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Campaign report</title>
<style>
body{font:14px/1.45 system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
table{border-collapse:collapse;width:100%}td,th{border:1px solid #ccc;padding:.35em .5em;vertical-align:top}
.v{font-weight:bold;white-space:nowrap}.PASS{color:#0a0;}.FAIL{color:#c00}.NOTRUN{color:#a60}.LISTING{color:#555}
ul{margin:.2em 0;padding-left:1.2em}code{font-size:90%}
</style></head><body>
<h1>Campaign report: {{ c.overall }}</h1>
<p>{{ c.runs }} log(s); config(s) {{ c.configs|join(', ') }}; {{ c.counts['PASS'] }} PASS, {{ c.counts['FAIL'] }} FAIL,
{{ c.counts['NOT RUN'] }} NOT RUN. The checklist is section 8 of the seed lesson; an item is PASS only where its whole
check ran on every run it covers.</p>
<table><tr><th>section</th><th>check</th><th>verdict</th><th>evidence</th><th>runs</th></tr>
{% for i in c['items'] %}<tr id="{{ i.key }}"><td>{{ i.section }}</td><td>{{ i.title }}</td>
<td class="v {{ i.verdict|replace(' ', '') }}">{{ i.verdict }}</td>
<td><ul>{% for e in i.evidence %}<li>{{ e }}</li>{% endfor %}</ul>{% if i.reason %}<p><b>not run:</b> {{ i.reason }}</p>{% endif %}</td>
<td>{% for r in i.runs[:12] %}{% if links.get(r) %}<a href="{{ links[r] }}">{{ r }}</a>{% else %}{{ r }}{% endif %}{% if not loop.last %}, {% endif %}{% endfor %}{% if i.runs|length > 12 %} ...{% endif %}</td></tr>
{% endfor %}</table>
<h2>Runs</h2><table><tr><th>run</th><th>scenario</th><th>seed</th><th>status</th><th>interventions</th><th>false</th><th>missed</th></tr>
{% for r in runs %}<tr><td>{% if links.get(r.run_id) %}<a href="{{ links[r.run_id] }}">{{ r.run_id }}</a>{% else %}{{ r.run_id }}{% endif %}</td>
<td>{{ r.scenario }}</td><td>{{ r.seed }}</td><td>{{ r.status }}{% if r.error %}: {{ r.error }}{% endif %}</td>
<td>{{ r.n_total }}</td><td>{{ r.n_false }}</td><td>{{ r.missed_faults }}</td></tr>{% endfor %}</table>
</body></html>
"""

_MD = """# Campaign report: {{ c.overall }}

{{ c.runs }} log(s); config(s) {{ c.configs|join(', ') }}; {{ c.counts['PASS'] }} PASS, {{ c.counts['FAIL'] }} FAIL, {{ c.counts['NOT RUN'] }} NOT RUN.
The checklist is section 8 of the seed lesson; an item is PASS only where its whole check ran on every run it covers.

{% for i in c['items'] %}## {{ i.verdict }}: {{ i.title }} (section {{ i.section }})

{% for e in i.evidence %}- {{ e }}
{% endfor %}{% if i.reason %}
Not run: {{ i.reason }}
{% endif %}{% if i.runs %}
Runs: {% for r in i.runs[:12] %}{% if links.get(r) %}[{{ r }}]({{ links[r] }}){% else %}{{ r }}{% endif %}{% if not loop.last %}, {% endif %}{% endfor %}{% if i.runs|length > 12 %} ...{% endif %}
{% endif %}
{% endfor %}"""

_ENV = jinja2.Environment(autoescape=False, undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
_HTML_ENV = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)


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
    html = _HTML_ENV.from_string(_HTML).render(c=checklist, runs=rows, links=links)
    md = _ENV.from_string(_MD).render(c=checklist, links=links)
    return html, md


def write_campaign(checklist: dict, runs, out: Path) -> list[Path]:
    import json

    html, md = render_campaign(checklist, runs, out)
    paths = [out / "campaign.html", out / "campaign.md", out / "checklist.json"]
    paths[0].write_text(html, "utf-8")
    paths[1].write_text(md, "utf-8")
    paths[2].write_text(json.dumps(checklist, indent=2, default=str) + "\n", "utf-8")
    return paths
