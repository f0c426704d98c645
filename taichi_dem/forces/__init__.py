"""Pure force laws as ``@ti.func``: no fields, no state; each is testable alone.

Conventions shared by every law (stated once here):
  * SI units; ``n`` is the unit normal pointing from particle i towards its partner j
    (a particle or a wall's contact point);
  * ``delta`` is the overlap, positive when the surfaces interpenetrate
    (delta = r_i + r_j - |x_j - x_i| for two spheres);
  * ``vn`` is the normal approach speed, dδ/dt = (v_c · n), positive when closing;
  * every function returns the force (and torque) acting on particle i; the partner gets
    the opposite force. Gather kernels evaluate the pair from both sides with the same
    expression shapes, so F_ji is the exact floating-point negation of F_ij.
"""
