"""Errors raised on bad user input. Each names the file/field/value at fault."""


class StagejaxError(Exception):
    """Base class: a user-facing error with a message that says what to fix."""


class ConfigError(StagejaxError, ValueError):
    """Unknown preset, bad config field, or a config that does not match an artifact."""


class UnknownTaskError(StagejaxError, ValueError):
    """A task id or name that is not one of LIBERO-10's ten tasks."""


class InputError(StagejaxError, ValueError):
    """A malformed array handed to a public function (wrong shape, bad init state, ...)."""


class AnnotationError(StagejaxError, ValueError):
    """A stage-annotation file that breaks a rule; the message names task, demo and field."""


class CheckpointError(StagejaxError, ValueError):
    """A checkpoint that is missing, corrupt, or made by an incompatible config."""
