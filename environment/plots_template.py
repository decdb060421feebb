"""Write DVC's HTML template for `dvc plots show` with vega, vega-lite and vega-embed inlined, so the charts
render offline (DVC's own page loads them from a CDN and is blank without one).

The scripts come from the `vl-convert-python` package (a PyPI wheel that bundles them); run by
environment/setup.sh, which also sets the template as this clone's `plots.html_template` (.dvc/config.local).
Usage: python environment/plots_template.py OUT.html
"""
import sys
from pathlib import Path

import vl_convert

PAGE = """<!DOCTYPE html>
<html>
<head>
    {refresh_tag}
    <meta charset="utf-8">
    <title>caevpr: dvc plots show</title>
    <!-- vega %s, vega-lite, vega-embed %s: inlined from vl-convert-python %s (no CDN needed) -->
    <script type="text/javascript">%s</script>
    <style>table { border-spacing: 15px; } body { font-family: sans-serif; }</style>
</head>
<body>
    {plot_divs}
</body>
</html>
"""


def main(out: str) -> None:
    from importlib.metadata import version

    bundle = vl_convert.javascript_bundle()
    for placeholder in ("{plot_divs}", "{scripts}", "{refresh_tag}"):
        if placeholder in bundle:  # DVC fills these by plain replacement
            raise SystemExit(f"the vega bundle contains {placeholder}: cannot make a DVC template of it")
    page = PAGE % (vl_convert.get_vega_version(), vl_convert.get_vega_embed_version(),
                   version("vl-convert-python"), bundle.replace("</script", "<\\/script"))
    target = Path(out)
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(target)
    print(f"{target}: dvc plots template, {len(page) / 1e6:.1f} MB, scripts inlined")


if __name__ == "__main__":
    main(*sys.argv[1:2] or [".dvc/plots_template.html"])
