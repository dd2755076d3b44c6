"""The kernels compile where numba cannot cache them (a read-only install, a user without a home):
numba's refusal at import is not the user's problem."""

import hil.jit as J


def test_njit_compiles_without_its_cache_where_numba_refuses_one(monkeypatch):
    real = J._njit
    asked = []

    def refusing(**options):
        asked.append(options.get("cache"))
        if options.get("cache"):
            raise RuntimeError("cannot cache function 'add': no locator available for file 'x.py'")
        return real(**options)

    monkeypatch.setattr(J, "_njit", refusing)

    @J.njit(cache=True, nogil=True)
    def add(x, y):
        return x + y

    assert add(2.0, 3.5) == 5.5
    assert asked == [True, False]  # tried with the cache, then compiled without it


def test_njit_keeps_the_cache_where_it_can():
    asked = []
    real = J._njit

    def recording(**options):
        asked.append(options)
        return real(**{**options, "cache": False})

    J_njit, J._njit = J._njit, recording
    try:

        @J.njit(cache=True)
        def twice(x):
            return 2 * x

        assert twice(4) == 8 and asked == [{"cache": True}]
    finally:
        J._njit = J_njit
