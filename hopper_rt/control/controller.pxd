# Types of controller.py for the compiled core (Cython's "augmenting .pxd"): the laws live in
# controller.py only; this file makes its Controller a C-typed class and types the locals of
# its per-tick methods (C doubles, typed memoryviews for element access to the arrays).
import cython

@cython.locals(a0=cython.double, a1=cython.double, a2=cython.double, b0=cython.double,
               b1=cython.double, b2=cython.double)
cdef double _dot3(object a, object b) except? -1.0

cdef bint _within_budget(double f, double tau0, double tau1, double acc0, double acc1,
                         double i_act, double limit)

cdef class Controller:
    cdef public object model
    cdef public object config
    cdef public double m_tot, g, lu, ll, k_leg, d_leg, k_foot, d_foot
    cdef public double y_liftoff_m, y_start_m, tau_limit_nm, i_act
    cdef public object state
    cdef public object kin
    cdef public object viscous
    cdef public object _q3, _v3  # the tests look at the stance model's state
    cdef double[::1] _q3v, _v3v, _tau_v
    cdef public object _Jx, _Jy  # the compiled tick's ControllerCore loads and stores them
    cdef bint _debounced

    @cython.locals(h=cython.double, kn=cython.double, dh=cython.double, dk=cython.double,
                   q3=cython.double[::1], v3=cython.double[::1], foot_x=cython.double,
                   foot_y=cython.double, com_y=cython.double, vcom_y=cython.double)
    cpdef kinematics(self, q, dq)

    cdef _enter(self, object phase, double t_s)

    @cython.locals(q0=cython.double, q1=cython.double, dq0=cython.double, dq1=cython.double,
                   left=cython.bint, compressed=cython.bint, settled=cython.bint,
                   tau=cython.double[::1], th=cython.double, blend=cython.double,
                   since=cython.double, w=cython.double, k=cython.double, d=cython.double,
                   f=cython.double, limit=cython.double, j=cython.int)
    cpdef update(self, double t_s, q, dq, bint contact, est, kin=*)

    @cython.locals(q3=cython.double[::1], v3=cython.double[::1], g0=cython.double,
                   g1=cython.double, vy=cython.double, b0=cython.double, b1=cython.double,
                   b2=cython.double, rx=cython.double, ry=cython.double, det=cython.double,
                   a00=cython.double, a01=cython.double, a11=cython.double,
                   i00=cython.double, i01=cython.double, i11=cython.double,
                   lx0=cython.double, ly0=cython.double, gxh=cython.double,
                   gxk=cython.double, gyh=cython.double, gyk=cython.double,
                   cx=cython.double, cy=cython.double, b00=cython.double, b01=cython.double,
                   b10=cython.double, b11=cython.double, t0h=cython.double,
                   t0k=cython.double, t1h=cython.double, t1k=cython.double, i=cython.int)
    cdef tuple _stance_maps(self, double dh, double dk, object kin, bint lam_x_free)

    @cython.locals(limit=cython.double, i_act=cython.double, lam_y=cython.double,
                   f_min=cython.double, ak=cython.double, out=cython.double)
    cdef _null_horizontal_force(self, double[::1] tau, double dh, double dk, object kin)

    @cython.locals(limit=cython.double, i_act=cython.double, t0h=cython.double,
                   t1h=cython.double, t0k=cython.double, t1k=cython.double, a0h=cython.double,
                   a1h=cython.double, a0k=cython.double, a1k=cython.double, f=cython.double,
                   lo=cython.double, hi=cython.double, mid=cython.double)
    cdef _contact_consistent(self, double[::1] tau, double dh, double dk, object kin,
                             double f_up)

    @cython.locals(mg=cython.double, f=cython.double, d=cython.double)
    cpdef double touchdown_min_force_n(self, kin) except? -1.0

    @cython.locals(fx=cython.double)
    cdef _add_foot(self, double[::1] tau, object kin)

    @cython.locals(peak=cython.double, mg=cython.double, k=cython.double, disc=cython.double,
                   x=cython.double)
    cpdef double current_height_m(self, kin, est) except? -1.0

    @cython.locals(mg=cython.double, y=cython.double, e_cur=cython.double,
                   e_des=cython.double, e_prev=cython.double, dy=cython.double,
                   f=cython.double)
    cpdef double energy_shaping_force(self, kin, est) except? -1.0

    @cython.locals(err=cython.double)
    cdef _on_touchdown(self, double t_s, object est)
