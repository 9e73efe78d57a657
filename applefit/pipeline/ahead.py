"""How ``applefit run`` keeps the cores busy: the detection of the next frames runs while this frame is measured.

The detection is almost all onnxruntime, which releases the GIL; the geometry is many small
numpy calls, which hold it. :func:`detect_ahead` runs the detection of up to ``workers``
frames at once in a thread pool (one onnxruntime thread per model each) and hands the
results back in frame order, so the geometry in the calling thread never waits for a
detection that could have run earlier. :func:`one_blas_thread` keeps numpy's BLAS
(OpenBLAS) to one thread meanwhile: its pool threads would otherwise compete with these
threads for the same cores (``applefit bench detect --vs-ultralytics`` measures both).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from itertools import islice
from typing import TypeVar

from threadpoolctl import threadpool_limits

from applefit.errors import InputError

#: Frames ``applefit run`` detects at once: with one onnxruntime thread per model, two
#: detections and the geometry fill two cores.
DETECT_WORKERS = 2

Item = TypeVar("Item")
Result = TypeVar("Result")


def detect_ahead(detect: Callable[[Item], Result], items: Iterable[Item], *,
                 workers: int = DETECT_WORKERS) -> Generator[tuple[Item, Result], None, None]:
    """``(item, detect(item))`` for every item, in order, with up to ``workers`` detections running at once.

    ``items`` is read only as far as the detections in flight need (a bag is not read ahead
    of them). An exception of ``detect`` is raised when its item's turn comes. Closing the
    iterator early cancels the detections not yet started and waits for the running ones.
    The next ``workers`` detections are under way while the caller handles a result, so
    ``workers=1`` still detects the next frame while the caller measures this one.
    """
    if workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    return _ahead(detect, iter(items), workers)


def _ahead(detect: Callable[[Item], Result], source: Iterator[Item],
           workers: int) -> Generator[tuple[Item, Result], None, None]:
    pending: deque[tuple[Item, Future[Result]]] = deque()
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="applefit-detect") as pool:

        def fill() -> None:
            for item in islice(source, workers - len(pending)):
                pending.append((item, pool.submit(detect, item)))

        try:
            fill()
            while pending:
                item, future = pending.popleft()
                result = future.result()
                fill()  # before handing this one over: the next detections run while the caller works
                yield item, result
        finally:
            for _, waiting in pending:
                waiting.cancel()


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS on one thread inside the block (restored after it), for code that runs its own threads."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield
