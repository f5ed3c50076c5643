"""What a launcher reads in the recorder's ``~/status``."""

from __future__ import annotations

from typing import Any

__all__ = ["unmatched_topics"]


def unmatched_topics(status: dict[str, Any], expected: dict[str, int]) -> dict[str, int]:
    """Topics of ``expected`` (resolved name -> publishers) the recorder is not matched with yet.

    ``status`` is a decoded ``~/status`` message (``json.loads(msg.data)``). Empty once each
    topic's subscription is matched with at least the expected number of publishers: from then on
    the recorder gets every message they publish.

    Args:
        status: The latest ``~/status`` document.
        expected: Per resolved topic, how many publishers the launcher started.
    """
    matched = status.get("matched", {})
    return {t: n for t, n in expected.items() if matched.get(t, 0) < n}
