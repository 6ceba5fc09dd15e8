"""The API reference builds from the docstrings with no warnings (docs/api.py, pdoc)."""
import importlib.util
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs" / "api.py"


def test_the_api_reference_builds_with_warnings_as_errors(tmp_path):
    spec = importlib.util.spec_from_file_location("api_docs", DOCS)
    api = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(api)
    assert api.build(tmp_path) == []
    for page in ("beefilter/replay.html", "beefilter/model.html", "beefilter/view.html", "beefilter/native/replay.html",
                 "detection/hough.html"):
        assert (tmp_path / page).stat().st_size > 0, page
    assert "predict_days" in (tmp_path / "beefilter" / "filter.html").read_text()
