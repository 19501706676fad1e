"""structlog set-up: JSON lines for journald (stdout not a TTY), a console on a TTY.

JSON lines carry a ``<N>`` syslog-priority prefix when running under systemd
(JOURNAL_STREAM set), so ``journalctl -p warning`` filters by level.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

import structlog

_PRIORITY = {"debug": 7, "info": 6, "warning": 4, "error": 3, "critical": 2}


def _syslog_prefix(_logger: Any, method: str, event: dict[str, Any]) -> dict[str, Any]:
    event["_prio"] = _PRIORITY.get(method, 6)
    return event


class _PrefixedJson:
    def __init__(self) -> None:
        self._json = structlog.processors.JSONRenderer(sort_keys=False)

    def __call__(self, logger: Any, method: str, event: dict[str, Any]) -> str:
        prio = event.pop("_prio", 6)
        return f"<{prio}>" + str(self._json(logger, method, event))


def configure(level: str = "info", fmt: str = "auto", stream: Any = None) -> None:
    stream = stream or sys.stderr
    tty = hasattr(stream, "isatty") and stream.isatty()
    use_json = fmt == "json" or (fmt == "auto" and not tty)
    processors: list[Any] = [
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    if use_json:
        if os.environ.get("JOURNAL_STREAM"):
            processors += [_syslog_prefix, _PrefixedJson()]
        else:
            processors.append(structlog.processors.JSONRenderer())
    else:
        processors.append(structlog.dev.ConsoleRenderer(colors=tty))
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(
            getattr(logging, level.upper(), logging.INFO)
        ),
        logger_factory=structlog.PrintLoggerFactory(file=stream),
        cache_logger_on_first_use=False,
    )


def get(name: str) -> Any:
    return structlog.get_logger(name)
