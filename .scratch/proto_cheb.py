import sys; sys.path.insert(0, 'bench'); sys.path.insert(0, '.')
import numpy as np, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import run as R
layers, xz, t, dt = R.accuracy_setup(200000, jnp.float64)
xz = np.asarray(xz); t = np.asarray(t)
h_ref, n_ref, v_ref = R.exact_surface(layers, xz, t)
k = np.asarray(layers.k); w = np.asarray(layers.omega); a = np.asarray(layers.amplitude)
qa = np.asarray(layers.qa); d = np.asarray(layers.direction)
off = np.asarray(layers.offset) + np.asarray(layers.offset_velocity) * t[:, None]
x = xz - off
print("k", k, "A", a, "qa", qa, "sum qa k", (qa*k).sum())
def trig(p):
    phi = k * (p @ d.T) - w * t[:, None]
    return np.cos(phi), np.sin(phi)
def J_of(c, s):
    return np.eye(2)[None] - np.einsum("ml,li,lj->mij", qa * k * s, d, d)
def solve(J, b): return np.linalg.solve(J, b[..., None])[..., 0]
def outputs_at(p):
    c, s = trig(p)
    h = (a * s).sum(-1); J = J_of(c, s); gy = (a * k * c) @ d
    grad = solve(np.transpose(J, (0, 2, 1)), gy)
    return h, grad
def err(h, grad, tag):
    nrm = np.stack([-grad[:, 0], np.ones(len(h)), -grad[:, 1]], -1); nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip((nrm * n_ref).sum(-1), -1, 1)))
    print(f"{tag:40s} h {np.abs(h-h_ref).max():.2e}  n {ang.max():.4f} deg")
for R0 in (0, 1, 2):
    p = x.copy()
    for _ in range(R0):
        c, s = trig(p); p = x - (qa * c) @ d
    c, s = trig(p)
    F = p + (qa * c) @ d - x
    J = J_of(c, s)
    d1 = -solve(J, F)
    # second derivative of F: F''[u,u] = -sum qa k^2 cos (d.u)^2 d
    au = d1 @ d.T  # [M,8]
    F2 = -((qa * k**2 * c * au**2) @ d)
    d2 = -0.5 * solve(J, F2)
    err(*outputs_at(p + d1), f"{R0} rounds + Newton, eval")
    err(*outputs_at(p + d1 + d2), f"{R0} rounds + Chebyshev, eval")
    # Taylor outputs from p (Chebyshev step)
    for nm, D in (("newton", d1), ("cheb", d1 + d2)):
        aD = D @ d.T
        h0 = (a * s).sum(-1); gy = (a * k * c) @ d
        h2 = h0 + (gy * D).sum(-1) - 0.5 * (a * k**2 * s * aD**2).sum(-1)
        h3 = h2 - (1/6) * (a * k**3 * c * aD**3).sum(-1)
        Jt = J - np.einsum("ml,li,lj->mij", qa * k**2 * c * aD, d, d)
        gt = gy - (a * k**2 * s * aD) @ d
        grad = solve(np.transpose(Jt, (0, 2, 1)), gt)
        # second-order J, g
        Jt2 = Jt + 0.5*np.einsum("ml,li,lj->mij", qa * k**3 * s * aD**2, d, d)
        gt2 = gt - 0.5*(a * k**3 * c * aD**2) @ d
        grad2 = solve(np.transpose(Jt2, (0, 2, 1)), gt2)
        err(h2, grad, f"{R0} + {nm}, taylor h2 J1")
        err(h3, grad2, f"{R0} + {nm}, taylor h3 J2")
        print("   max |k d.D|", np.abs(k * aD).max())
