"""What a command needs of the completions it is given, checked before they are cached or used.

:class:`harness.completion.completer.Completer` checks what every command needs (one finite (M, 3) array per
crop, M >= 1). The commands need more of M: ICP registers at least :data:`harness.protocols.icp.MIN_POINTS` (3)
points (``harness registration``, every protocol), the visible-overlap estimator of ``harness
completeness`` at least 4, its coverage estimator 2 (a point spacing). A completion method that gives
fewer (a plugin, ``files:DIR``) used to end in a traceback from inside ICP or the estimator, after the
run had claimed its folder.

:func:`checked_completer` wraps a completer for :func:`harness.completion.completer.complete_cached` (its name and
fingerprint are passed on, so the cache keys do not change): each chunk's completions are checked before
they are cached, and :meth:`CheckedCompleter.check_all` checks the completions read from the cache too
(another command sharing ``--cache`` may have cached smaller ones). A refusal, and any refusal of the
method itself (a plugin that raises, a completion of NaN), is a :class:`harness.runs.run_folder.VoidRun`: one
line naming the model and the crop, exit code 2, and the run folder left as it was before the command.
"""
from __future__ import annotations

from typing import Sequence

from harness.runs.run_folder import VoidRun
from kitti_io.errors import DataError

__all__ = ["CheckedCompleter", "checked_completer"]


class CheckedCompleter:
    """A completer whose completions of fewer than ``min_points`` points void the run
    (:func:`checked_completer`)."""

    def __init__(self, completer, min_points: int, need: str, keys: dict[int, tuple[int, int]]):
        self.inner = completer
        self.min_points = int(min_points)
        self.need = need
        self.keys = keys  # id(points) of each crop -> its (frame, track_id)
        self.label = getattr(completer, "label", None) or completer.name

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def complete(self, crops):
        try:
            done = self.inner.complete(crops)
        except VoidRun:
            raise
        except DataError as e:  # the method's own refusal: its completions can give no result either
            raise VoidRun(e.path, e.reason) from None
        for (p, _), comp in zip(crops, done):
            self.check(self.keys.get(id(p)), comp)
        return done

    def check(self, key: tuple[int, int] | None, comp) -> None:
        """Refuse one completion (of the crop ``key``, (frame, track_id)) with fewer than ``min_points`` points."""
        n = len(comp)
        if n < self.min_points:
            where = "" if key is None else f" of track {key[1]} in frame {key[0]}"
            raise VoidRun(None, f"--model {self.label}: the completion{where} has {n} point{'s' if n != 1 else ''}; "
                                f"{self.need} needs at least {self.min_points}")

    def check_all(self, keys: Sequence[tuple[int, int]], completions: Sequence) -> None:
        """:meth:`check` every completion (those read back from the cache were not checked when made)."""
        for key, comp in zip(keys, completions):
            self.check(key, comp)


def checked_completer(completer, items: Sequence[tuple], keys: Sequence[tuple[int, int]], min_points: int,
                      need: str) -> CheckedCompleter:
    """``completer`` for ``complete_cached(…, items, …)``, refusing completions of fewer than ``min_points``
    points. ``keys``: the (frame, track_id) of each item, to name the crop; ``need``: what needs them, as the
    refusal says it (``'registration (ICP)'``: "... registration (ICP) needs at least 3")."""
    return CheckedCompleter(completer, min_points, need, {id(p): key for (p, _), key in zip(items, keys)})
