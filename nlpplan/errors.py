"""One error hierarchy for the package (a leaf module: every part may import it).

Every error nlpplan raises on purpose derives from ``NlpplanError``; the command line maps
each to one line on stderr and exit status 2 (see the README's exit codes). The classes
also derive from the built-in error they refine (``ValueError``, ``RuntimeError``,
``ImportError``), so callers that catch those keep working.
"""

from __future__ import annotations


class NlpplanError(Exception):
    """Base of every error nlpplan raises on purpose.

    ``key``: the names of the arguments the message is about (one name or a tuple), as the
    raising API calls them (``"ProblemShape.n_free"``, ``"SolverOptions.max_iter"``); each
    appears in the message as it is. The app maps them to its config keys
    (``nlpplan.app.config.keys``). None: the message names no argument (or names it in the
    caller's terms already).
    """

    def __init__(self, *args, key: str | tuple[str, ...] | None = None):
        super().__init__(*args)
        self.key = key

    @property
    def keys(self) -> tuple[str, ...]:
        """``key`` as a tuple (empty without one)."""
        if self.key is None:
            return ()
        return (self.key,) if isinstance(self.key, str) else tuple(self.key)

    def __reduce__(self):  # keep ``key`` across processes (the sweep's workers)
        return (_rebuild, (type(self), self.args, self.key))


def _rebuild(cls, args, key):
    """An error of ``cls`` with ``args`` and ``key`` (unpickling ``NlpplanError``)."""
    return cls(*args, key=key)


class ConfigError(NlpplanError, ValueError):
    """Invalid configuration or argument; the message names the field (the config's dotted
    key in the app, the argument's own name in the core: ``key``), the value and what is
    valid."""


class SceneError(NlpplanError, ValueError):
    """Scene input that cannot be used (points, priors, files); the message names it."""


class ColmapError(SceneError):
    """A COLMAP model that cannot be read; the message names the file and line."""


class DegeneratePoseError(NlpplanError, ValueError):
    """A camera sits on its interest point or looks along the up vector."""


class SolverError(NlpplanError, ValueError):
    """A solver option or backend option that is not valid; the message names it."""


class SessionError(NlpplanError, ValueError):
    """Input to an online session (images, poses, observations, options) that cannot be
    used; the message names it and what is accepted."""


class CompileError(NlpplanError, RuntimeError):
    """The C compiler failed; the message holds the command and the compiler's output."""


class CacheError(CompileError):
    """The compile cache folder cannot be used (a file, not writable, ...); the message
    names the folder and the reason."""


class OutputError(NlpplanError, ValueError):
    """An output target nlpplan refuses to write: a file, a folder it did not write, an
    empty name; the message names the path and what is accepted."""


class ResultError(NlpplanError, RuntimeError):
    """The run finished but its result is not usable (every sweep point failed, a reported
    quantity is not finite); the folder is written, the command line exits with status 3."""


class Terminated(BaseException):  # noqa: N818 - an interrupt like KeyboardInterrupt, not an error
    """SIGTERM received (raised by the command line's handler so that cleanup runs).

    A ``BaseException`` like ``KeyboardInterrupt``: no ``except Exception`` swallows it."""


# Interrupts raised inside Python code that CasADi called (a Callback evaluating the point
# kernels): re-raised there, CasADi would print their traceback and turn them into an
# evaluation error; the callback fails its evaluation instead and leaves the interrupt here,
# and the solver raises it when the solve returns (``raise_deferred_interrupt``).
_DEFERRED: list[BaseException] = []


def defer_interrupt(exc: BaseException) -> None:
    """Keep ``exc`` (a ``KeyboardInterrupt`` or ``Terminated``) for ``raise_deferred_interrupt``."""
    _DEFERRED.append(exc)


def raise_deferred_interrupt() -> None:
    """Raise the first interrupt ``defer_interrupt`` kept (and forget them all); else nothing."""
    if _DEFERRED:
        exc = _DEFERRED[0]
        _DEFERRED.clear()
        raise exc


class MissingExtraError(NlpplanError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


def require_extra(module: str, extra: str, purpose: str):
    """Import optional ``module`` or raise ``MissingExtraError`` naming ``nlpplan[extra]``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise MissingExtraError(
            f"{purpose} needs the optional package {module!r}: "
            f"pip install 'nlpplan[{extra}]'") from err
