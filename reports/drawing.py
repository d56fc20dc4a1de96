"""A page's figures drawn together, on this process and ``n_jobs - 1`` loky workers.

Drawing is most of a report's time (matplotlib lays out and writes 22 SVG
figures: about 80 % of ``pmbc report`` on the default study), and every
figure function of :mod:`reports.figures` and :mod:`reports.figures_loops`
is pure: plain data in, a deterministic SVG string out (fixed hash salt, its
own rc context). So the sections do not draw: they call :func:`later`, which
records the call as a :class:`Drawing`, and :func:`draw_all` makes every
recorded call of the page's context at the end, sharing them between this
process and the workers as a sweep shares chunks
(:func:`robustness.pool.shared_results`), and puts each SVG string where its
Drawing was. Which process drew which figure changes no byte of the page
(``tests/test_report.py`` renders one page both ways and compares).
"""

from __future__ import annotations

from typing import Any, Callable

__all__ = ["Drawing", "later", "draw_all"]


class Drawing:
    """A figure call not made yet: ``fn(*args, **kwargs)``, which returns an SVG string."""

    __slots__ = ("fn", "args", "kwargs")

    def __init__(self, fn: Callable[..., str], args: tuple, kwargs: dict):
        self.fn, self.args, self.kwargs = fn, args, kwargs

    def __repr__(self) -> str:
        return f"Drawing({getattr(self.fn, '__qualname__', self.fn)})"


def later(fn: Callable[..., str], *args: Any, **kwargs: Any) -> Drawing:
    """Record ``fn(*args, **kwargs)`` (a module-level figure function, picklable arguments) for :func:`draw_all`."""
    return Drawing(fn, args, kwargs)


def _draw(job: tuple[int, Drawing]) -> tuple[int, str]:
    """In any process: one figure (a module-level function, so the workers can unpickle it)."""
    i, d = job
    return i, d.fn(*d.args, **d.kwargs)


def _slots(tree: Any, found: list) -> None:
    """``(container, key)`` of every Drawing in the dicts and lists of ``tree``, in page order."""
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for k, v in items:
        if isinstance(v, Drawing):
            found.append((tree, k))
        elif isinstance(v, (dict, list)):
            _slots(v, found)
        elif isinstance(v, tuple) and any(isinstance(x, Drawing) for x in v):
            # it cannot be replaced in place, and the page would show its repr instead of the figure
            raise TypeError(f"a figure ({next(x for x in v if isinstance(x, Drawing))!r}) sits in a tuple; "
                            "put it in a list or a dict")


def draw_all(tree: Any, n_jobs: int = 1) -> int:
    """Replace every :class:`Drawing` in ``tree`` (nested dicts and lists) by the SVG string it draws.

    Parameters
    ----------
    tree : dict or list
        A page's template context, changed in place.
    n_jobs : int
        Streams: this process and ``n_jobs - 1`` loky workers (1: all here, in page order).

    Returns
    -------
    int
        The figures drawn.
    """
    slots: list = []
    _slots(tree, slots)
    jobs = [(i, c[k]) for i, (c, k) in enumerate(slots)]
    if n_jobs > 1 and len(jobs) > 1:
        from pmbc.robustness.pool import shared_results

        results = shared_results(jobs, min(n_jobs, len(jobs)), _draw)
    else:
        results = map(_draw, jobs)
    for i, svg in results:
        c, k = slots[i]
        c[k] = svg
    return len(jobs)
