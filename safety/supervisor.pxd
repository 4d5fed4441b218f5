# Types of supervisor.py for the compiled core (Cython's "augmenting .pxd"): the laws live in
# supervisor.py only; this file gives its Supervisor C-typed attributes and its per-tick
# helpers C-typed locals. The per-joint lists of supervisor.py are C arrays here: supervisor.py
# indexes them through self (a local alias of a C array would be a copy).
import cython

cdef class Supervisor:
    cdef public object limits
    cdef public double period_s
    cdef public Py_ssize_t max_records
    cdef public object out
    cdef double[::1] _out_v
    cdef double _prev_out[2]
    cdef double _prev_q[2]
    cdef long long _frozen[2]
    cdef double _frozen_tau[2]
    cdef public list faults
    cdef public list clamps
    cdef public dict clamp_counts
    cdef public bint latched
    cdef public long long latch_tick
    cdef public long long tick
    cdef long long _overruns
    cdef bint _reset_prev
    cdef public bint needs_enable
    cdef bint _trusted[2]
    cdef double _pre_trip[2]
    cdef public object ring
    cdef double[:, ::1] _ring_v
    cdef public Py_ssize_t ring_pos
    cdef public list dumps
    cdef double _q[2]
    cdef double _v[2]
    cdef double _m[2]
    cdef double _outs[2]
    cdef int _block[2]
    cdef double _v_pos[2]
    cdef dict __dict__  # a test build may replace trip() on an instance (the fault matrix)

    @cython.locals(j=cython.int, finite=cython.bint, fresh=cython.bint, trusted=cython.bint,
                   t=cython.double, dt=cython.double, cmd0=cython.double, cmd1=cython.double,
                   d=cython.double, vmax=cython.double, lo=cython.double, hi=cython.double,
                   x=cython.double, v=cython.double, tau=cython.double, u=cython.double,
                   tl=cython.double, step=cython.double, p=cython.double,
                   room_hi=cython.double, room_lo=cython.double, prev=cython.double,
                   step_q=cython.double, bound=cython.double, inconsistent=cython.bint,
                   since=cython.double, decay=cython.double, o0=cython.double,
                   o1=cython.double, k=Py_ssize_t, out=cython.double[::1],
                   ring=cython.double[:, ::1])
    cdef object _check(self, object meas, double q0, double q1, double v0, double v1,
                       double m0, double m1, double c0, double c1, Py_ssize_t missed_frames,
                       Py_ssize_t stale_ticks, bint out_of_order, bint overrun,
                       double lateness_s, bint watchdog_ok, double stall_s)

    cdef _clamp(self, str kind, int j, double value, double limit)

    @cython.locals(tol=cython.double, u=cython.double, bound=cython.double, p=cython.double,
                   towards_zero=cython.bint)
    cdef double _damp(self, int j, double x, double v, double v_pos, bint fresh, double decay,
                      double step)
