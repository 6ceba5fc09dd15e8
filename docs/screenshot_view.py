"""Make docs/view.png: the season viewer of the default simulated season, smoothed, with its
truth, on day boundary 12 with the brood-nest cell of most observations open.

    python docs/screenshot_view.py

Needs Debian's chromium and chromium-driver and the test extra's selenium.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from beefilter.cli import main
from beefilter.season import read_season
from beefilter.view import headless_chromium

OUT = Path(__file__).with_name("view.png")


def run() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        s, b, v = tmp / "season.h5", tmp / "beliefs.h5", tmp / "view.html"
        for argv in (["simulate", "-o", str(s), "--seed", "0"], ["replay", str(s), "-o", str(b), "--smooth", "-q"],
                     ["view", str(b), "--truth", str(tmp / "season.truth.h5"), "-o", str(v)]):
            if main(argv) != 0:
                sys.exit(f"beefilter {argv[0]} failed")
        season = read_season(s)
        counts = np.bincount(season.observations.cell[season.observations.sensor == 2], minlength=season.num_cells)
        cell = int(np.argmax(counts))  # most E rows: in the brood nest
        driver = headless_chromium("1240,1300")
        try:
            driver.get(v.as_uri())
            driver.execute_async_script("""
                const done = arguments[arguments.length - 1];
                const wait = () => (window.beefilterView && window.beefilterView.ready) ? done() : setTimeout(wait, 50);
                wait();""")
            driver.execute_script(f"window.beefilterView.setDay(11); window.beefilterView.openCell({cell})")
            driver.save_screenshot(str(OUT))
        finally:
            driver.quit()
    print(f"wrote {OUT}")


if __name__ == "__main__":
    run()
