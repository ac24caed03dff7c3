"""The driver without collisions: every particle follows its own events, independently of the others.

Samples are taken BATCH at a time (engine/sampling.py): the chunks of particles walk through the batch's sample
times on several threads, then the batch is finished on one; at the end of a call the state is carried to its end
time (each particle's own events before it processed).
"""


from .events import own_events_before
from .jit import kernel
from .sampling import BATCH, finish_args, finish_batch, sample_args, sample_chunks, start_batch
from .stats import NCHUNK
from .threads import run_chunks


@kernel(_nrt=False)
def carry_chunks(c_lo, c_hi, F, I, key, P, t, bad):
    """Own events strictly before ``t`` of the particles of chunks c_lo .. c_hi - 1; bad[c]: a particle whose
    turbulence became undefined, or -1."""
    n = F.shape[0]
    for c in range(c_lo, c_hi):
        bad[c] = -1
        for i in range(c * n // NCHUNK, (c + 1) * n // NCHUNK):
            if not own_events_before(F, I, key, i, t, P):
                bad[c] = i
                break


def run_independent(state, P, obs, buf, k, k_stop, t_end, dt):
    """Advance independent particles to ``t_end``, taking samples k < k_stop at k * dt, BATCH at a time.

    The caller sets k_stop to include a sample whose time exceeds t_end by round-off only (3 * 0.1 > 0.3).
    Returns (next sample index, bad particle index or -1).
    """
    chunk_args = sample_args(state, P, obs, buf)
    finish = finish_args(state, obs, buf)
    while k < k_stop:
        nb_ = min(BATCH, k_stop - k)
        start_batch(obs.station_k, buf.lag0, k)
        run_chunks(sample_chunks, NCHUNK, *chunk_args, k, nb_, dt, True)
        bad = finish_batch(*finish, k, nb_, dt)
        if bad >= 0:
            return k, bad
        k += nb_
    run_chunks(carry_chunks, NCHUNK, state.F, state.I, state.key, P, t_end, buf.bad)
    for c in range(NCHUNK):
        if buf.bad[c] >= 0:
            return k, int(buf.bad[c])
    return k, -1
