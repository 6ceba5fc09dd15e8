"""What a result was measured on, for the line each script writes above its table."""
from __future__ import annotations

import os
import platform


def host() -> str:
    """E.g. ``"x86_64, cpu, 2 cores"``: the architecture, the processor (``cpu`` where Python
    cannot name it) and the cores this process may run on."""
    return f"{platform.machine()}, {platform.processor() or 'cpu'}, {len(os.sched_getaffinity(0))} cores"
