"""Counter-based random numbers: one seed, an independent stream per particle.

A draw is a pure function of (seed, particle, counter), so a run does not depend on thread scheduling, on the order in
which particles are processed, or on how often the caller observes. SplitMix64 (Steele, Lea & Flood 2014) serves as
the mixing function; normals come from the Box-Muller transform.
"""

import math

import numpy as np

from .jit import kernel

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO53 = 1.0 / 9007199254740992.0


@kernel()
def splitmix64(x):
    z = x + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@kernel()
def particle_key(seed, particle):
    """The 64-bit key of one particle's stream."""
    return splitmix64(splitmix64(np.uint64(seed)) ^ splitmix64(np.uint64(particle) + _GOLDEN))


@kernel()
def uniform(key, counter):
    """A double in (0, 1) from the stream ``key`` at position ``counter``."""
    return ((splitmix64(key ^ splitmix64(np.uint64(counter))) >> _S11) + 0.5) * _TWO53


@kernel()
def normal_pair(key, counter):
    """Two independent standard normals (Box-Muller) from uniforms ``2 counter`` and ``2 counter + 1``."""
    # the counters as uint64, as every other caller passes them: one compiled uniform, not one per integer type
    u1 = uniform(key, np.uint64(2 * counter))
    u2 = uniform(key, np.uint64(2 * counter + 1))
    r = math.sqrt(-2.0 * math.log(u1))
    return r * math.cos(2.0 * math.pi * u2), r * math.sin(2.0 * math.pi * u2)


@kernel()
def eddy_normals(key, eddy):
    """Three independent standard normals for the ``eddy``-th eddy of a particle."""
    z0, z1 = normal_pair(key, 2 * eddy)
    z2, _ = normal_pair(key, 2 * eddy + 1)
    return z0, z1, z2


_PHASE = np.uint64(0x5851F42D4C957F2D)


@kernel()
def eddy_phase(key):
    """A uniform number in (0, 1) for the phase of a particle's first eddy (a stream of its own: the eddies' normals
    are untouched)."""
    return uniform(key ^ _PHASE, np.uint64(0))


_PARTITION = np.uint64(0x2545F4914F6CDD1D)
_OFFSET = np.int64(1 << 40)     # lattice indices are shifted by this before hashing (they may be negative)


@kernel()
def partition_key(seed):
    """The 64-bit key of the coherent eddies' partition of a run (engine/partition.py): a stream of its own, apart
    from every particle's."""
    return splitmix64(splitmix64(np.uint64(seed) ^ _PARTITION) + _GOLDEN)


@kernel()
def partition_phase(key):
    """The phase in [0, 1) of the partition's generations."""
    return uniform(key, np.uint64(0))


@kernel()
def generation_key(key, generation):
    """The key of one generation of the partition."""
    return splitmix64(key ^ splitmix64(np.uint64(np.int64(generation) + _OFFSET)))


@kernel()
def generation_offsets(key, generation):
    """Three uniforms in (0, 1): the random offsets of one generation's lattice (fractions of a cell)."""
    gk = generation_key(key, generation)
    return uniform(gk, np.uint64(0)), uniform(gk, np.uint64(1)), uniform(gk, np.uint64(2))


@kernel()
def cell_normals(key, generation, ix, iy, iz):
    """Three independent standard normals for the cell (ix, iy, iz) of one generation (indices already reduced
    modulo the cells per period where the domain is periodic)."""
    ck = splitmix64(generation_key(key, generation) ^ splitmix64(np.uint64(np.int64(ix) + _OFFSET)))
    ck = splitmix64(ck ^ splitmix64(np.uint64(np.int64(iy) + _OFFSET) + _GOLDEN))
    ck = splitmix64(ck ^ splitmix64(np.uint64(np.int64(iz) + _OFFSET) + _PARTITION))
    z0, z1 = normal_pair(ck, np.int64(1))
    z2, _ = normal_pair(ck, np.int64(2))
    return z0, z1, z2
