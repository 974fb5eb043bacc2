"""Build plot_templates/offline.html: DVC's plot page with vega, vega-lite and vega-embed inlined, so
`dvc plots show --html-template plot_templates/offline.html` renders without network (DVC's default page loads
them from a CDN). The versions are the ones dvc-render's default page names.

    npm pack vega@5.20.2 vega-lite@5.2.0 vega-embed@6.18.2      # in an empty folder DIR
    .venv/bin/python plot_templates/build_offline_html.py DIR         # from the project root
"""

from __future__ import annotations

import sys
import tarfile
from pathlib import Path

PACKAGES = (
    ("vega-5.20.2.tgz", "package/build/vega.min.js"),
    ("vega-lite-5.2.0.tgz", "package/build/vega-lite.min.js"),
    ("vega-embed-6.18.2.tgz", "package/build/vega-embed.min.js"),
)
HEAD = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>armpipe: DVC plots</title>
<style>body{font-family:"DejaVu Sans",Helvetica,Arial,sans-serif;margin:16px}
body>div{display:inline-block;vertical-align:top;margin:0 18px 18px 0}</style>
"""


def build(folder: Path, out: Path) -> None:
    scripts = []
    for archive, member in PACKAGES:
        with tarfile.open(folder / archive) as tar:
            source = tar.extractfile(member)
            if source is None:
                raise SystemExit(f"{archive}: {member} missing")
            text = source.read().decode("utf-8")
        if "</script" in text.lower():
            text = text.replace("</script", "<\\/script").replace("</SCRIPT", "<\\/SCRIPT")
        scripts.append(f"<!-- {archive.removesuffix('.tgz')} -->\n<script>{text}</script>\n")
    page = HEAD + "".join(scripts) + "</head>\n<body>\n{plot_divs}\n</body>\n</html>\n"
    out.write_text(page, encoding="utf-8")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: build_offline_html.py FOLDER_WITH_NPM_TARBALLS")
    build(Path(sys.argv[1]), Path(__file__).resolve().parent / "offline.html")
