"""The event queue of the collision engine: a binary min-heap of event times with their data.

ht (cap,) holds the times, hd (cap, 5) for each: kind, particle a, particle b, and the trajectory versions (stamps)
of a and b that the event was predicted from. An event is valid only if both stamps are unchanged when it is
popped: a particle's other predicted events are never searched for and removed, they lapse.
"""

import numpy as np

from .jit import kernel


@kernel()
def heap_grow(ht, hd):
    """The queue with twice the room (explicit copies: slice assignments cost seconds of compilation)."""
    cap = ht.shape[0]
    ht2 = np.empty(2 * cap)
    hd2 = np.empty((2 * cap, 5), np.int64)
    for q in range(cap):
        ht2[q] = ht[q]
        for c in range(5):
            hd2[q, c] = hd[q, c]
    return ht2, hd2


@kernel(_nrt=False)
def heap_push(ht, hd, n, t, kind, a, b, sa, sb):
    """Insert an event (capacity checked by the caller). Returns the new size."""
    pos = n
    while pos > 0:
        parent = (pos - 1) >> 1
        if ht[parent] <= t:
            break
        ht[pos] = ht[parent]
        for c in range(5):
            hd[pos, c] = hd[parent, c]
        pos = parent
    ht[pos] = t
    hd[pos, 0] = kind
    hd[pos, 1] = a
    hd[pos, 2] = b
    hd[pos, 3] = sa
    hd[pos, 4] = sb
    return n + 1


@kernel(_nrt=False)
def heap_pop(ht, hd, n):
    """Remove the root (the caller has read it). Returns the new size."""
    n -= 1
    if n == 0:
        return 0
    t = ht[n]
    pos = 0
    while True:
        child = 2 * pos + 1
        if child >= n:
            break
        if child + 1 < n and ht[child + 1] < ht[child]:
            child += 1
        if ht[child] >= t:
            break
        ht[pos] = ht[child]
        for c in range(5):
            hd[pos, c] = hd[child, c]
        pos = child
    ht[pos] = t
    for c in range(5):
        hd[pos, c] = hd[n, c]
    return n
