"""The scene engine: BDDL tasks, procedural objects, predicates, rendering, initial states."""

import logging

# robosuite logs set-up chatter on import and on every env construction: hints about a
# private macro file, robots and IK we do not use, controller config paths. Keep its real
# warnings and errors.
_CHATTER = ("macro file", "setup_macros", "robosuite_models", "mink-based")


def _drop_robosuite_chatter(record: logging.LogRecord) -> bool:
    if record.levelno < logging.WARNING:
        return False
    return not any(text in record.getMessage() for text in _CHATTER)


logging.getLogger("robosuite_logs").addFilter(_drop_robosuite_chatter)
