"""Controller blocks, one module each (see docs/extending.md).

Compiled entry points of every controller module, at its row base b of it:

    output(t, x, dx, y, w, it, fp, b)   from the measurement (w[it[IT_WMEAS]:]) and the
                                        reference (y[q_ref], y[dq_ref], w[W_REF]):
                                        its signals and y[tau_cmd]; it may leave
                                        values in its scratch for update
    update(t, x, dx, y, w, it, fp, b)   after the actuator: its state derivatives
                                        dx[xo : xo + xn], which may use the applied
                                        torque y[tau]
"""
