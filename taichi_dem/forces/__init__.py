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

Precision: a bare float literal in Taichi has the type of ``ti.init(default_fp=...)`` and
would promote float32 arithmetic to float64, so every constant that multiplies a force-law
quantity is written ``typed(c, x)``: the constant in the type of the quantity ``x``.
"""
import taichi as ti


@ti.func
def typed(value: ti.template(), like):
    """``value`` (a Python number, or an expression) in the type of the scalar expression
    ``like``, decided when the kernel is compiled."""
    return ti.cast(value, like.ptr.get_rvalue_type())
