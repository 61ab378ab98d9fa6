"""The node group "Woodscan Wood BSDF": the artist wood BSDF of ``osl/woodscan_wood.osl``
from stock nodes, for Cycles and EEVEE (design: docs/shaders.md).

The fiber term is the OSL's lobes along the highlight band (``FiberLobe 1``), transcribed with
:mod:`shaders.node_builder` and made to fit Cycles' SVM stack (:func:`_band_lobes`); the comments
of the OSL explain each step.
"""
from __future__ import annotations

import math

import bpy

from .node_builder import NodeBuilder, Scalar, Vec, call, new_socket as _new_socket, subgroup, versioned_group

NODE_GROUP_NAME = "Woodscan Wood BSDF"
# Angles (degrees from the normal) of the Toon BSDF segments that make the Cycles diffuse.
TOON_NODES = (0, 20, 40, 55, 65, 75, 82, 90)
VERSION = 12
# The fiber band (as the OSL's FiberLobe 1): lobes, the widest alpha, the overlap of neighbours, the span
# of meridians where the highlight cone is below the surface, Newton steps on the model and on the cone.
BAND_LOBES = 5      # the OSL's 7 would not fit Cycles' SVM stack (255 floats): docs/shaders.md
BAND_MAX_ALPHA = 0.7
BAND_OVERLAP = 0.9
BAND_SPAN = 0.6
BAND_NEWTON = 3
BAND_NEWTON_EEVEE = 2  # and no horizon fit: EEVEE's uniform block (64 KiB) holds no more (docs/shaders.md)
BAND_NEWTON_STEP = 0.2  # rad, the most one Newton step on the model moves
BAND_CONE = 2
# The weights' sums S_k take the lobes up to BAND_REACH places from k: with all 5, the far lobes' tails
# lowered the weights (flat sample rel RMSE 0.0424 against 0.0409, NumPy, docs/shaders.md).
BAND_REACH = 1
# The horizon fit (_band_lobes) at grazing views: in full where wo_z < HORIZON_VIEW, off above HORIZON_VIEW_END.
HORIZON_VIEW = 0.5
HORIZON_VIEW_END = 0.7
LOG_FLOOR = math.log(1e-30)
# Coat roughness in Principled's convention (GGX alpha = r^2): sqrt of the model's default alpha 0.05.
COAT_ROUGHNESS = 0.2236


def _fresnel_t(x, eta):
    """1 - unpolarized dielectric Fresnel at cos x (scalars), as fresnel_dielectric_unpolarized."""
    c = x.clamp(0.0, 1.0)
    cos_t = (1.0 - (1.0 - c * c) / (eta * eta)).max(0.0).sqrt()
    r_s = (c - eta * cos_t) / (c + eta * cos_t)
    r_p = (eta * c - cos_t) / (eta * c + cos_t)
    return 1.0 - 0.5 * (r_s.sq() + r_p.sq())


def _beckmann_lambda(ax, ay, vx, vy, vz):
    """Cycles' Beckmann Smith Lambda (rational approximation), as in the OSL."""
    sq = ((ax * vx).sq() + (ay * vy).sq()) / (vz * vz).max(1e-8)
    a = 1.0 / sq.max(0.39).sqrt()
    lam = ((0.396 * a - 1.259) * a + 1.0) / ((2.181 * a + 3.535) * a)
    return sq.lt(0.39).where(0.0, lam)


def _mean_transmittance_fit():
    """Quadratic in ior for <T> = int T(mu) 2 mu dmu (the OSL computes it exactly)."""
    import numpy as np
    etas = np.linspace(1.2, 2.0, 33)
    mu = (np.arange(64) + 0.5) / 64
    means = []
    for eta in etas:
        sin2_t = (1 - mu * mu) / (eta * eta)
        cos_t = np.sqrt(1 - sin2_t)
        r_s = (mu - eta * cos_t) / (mu + eta * cos_t)
        r_p = (eta * mu - cos_t) / (eta * mu + cos_t)
        means.append(np.mean((1 - 0.5 * (r_s ** 2 + r_p ** 2)) * 2 * mu))
    return [float(c) for c in np.polyfit(etas, means, 2)]


_F, _V = "NodeSocketFloat", "NodeSocketVector"
_MODEL_IN = [("U", _V), ("PsiO", _F), ("Eta", _F), ("Beta", _F), ("To", _F)]


def _s_dot_u(w, u, eta):
    """s(w) . u (docs/spec.md section 2), w and u Vecs in the sample frame."""
    x, y, _ = w.xyz()
    ux, uy, uz = u.xyz()
    s_z = (1.0 - (x * x + y * y) / (eta * eta)).max(0.0).sqrt()
    return (x * ux + y * uy) / eta + uz * s_z


def _model_log_body(b, v):
    """model_log() of the OSL: log of the fiber term with T(wi) T(wo) wi_z, LOG_FLOOR below the horizon."""
    w, eta, beta, psi_o = v["W"], v["Eta"], v["Beta"], v["PsiO"]
    z = w.xyz()[2]
    psi_i = _s_dot_u(w, v["U"], eta).asin()
    psi_h = psi_o + psi_i
    c = (0.5 * (psi_o - psi_i)).cos()
    value = ((v["To"] * _fresnel_t(z, eta) * z).max(1e-30).log() - psi_h * psi_h / (2.0 * beta * beta)
             - (beta * math.sqrt(2.0 * math.pi)).log() - 2.0 * c.max(1e-30).log())
    return {"Log": Scalar(b, 0.0).lt(z).where(value.max(LOG_FLOOR), LOG_FLOOR)}


def _lobe_body(b, v):
    """One meridian of the band (the OSL's loop body over j): the ridge point P, the lobe's normal N
    and tangent T, its alpha across, the model at P (0: no lobe) and the horizon fit's values
    (_band_lobes); the same for EEVEE (suffix "E"), from the ridge point after BAND_NEWTON_EEVEE of the
    BAND_NEWTON steps and without the horizon fit; and "ThE", the meridian angle after those steps
    (what the next lobe waits for: both engines compute it)."""
    S = lambda value: Scalar(b, value)  # noqa: E731
    log_group = subgroup(".Woodscan Band Log", VERSION, [("W", _V)] + _MODEL_IN, [("Log", _F)], _model_log_body)
    common = {k: v[k] for k, _ in _MODEL_IN}
    model_log = lambda w: call(b, log_group, W=w, **common)["Log"]  # noqa: E731
    t_axis, u, eta, psi_o_in = v["TAxis"], v["U"], v["Eta"], v["PsiO"]
    ph = v["Ph"]
    mer = v["MX"] * ph.cos() + v["MY"] * ph.sin()
    tz, mz = t_axis.xyz()[2], mer.xyz()[2]
    rz = (tz * tz + mz * mz).sqrt()
    th0 = tz.f("ARCTAN2", mz)
    half = (0.02 / rz.max(1e-6)).min(1.0).f("ARCCOSINE")
    lo = (th0 - half).max(-math.pi / 2 + 1e-3)
    hi = (th0 + half).min(math.pi / 2 - 1e-3)
    on = lambda t: t_axis * t.sin() + mer * t.cos()  # noqa: E731
    # the start: the meridian's crossing of the linearised cone, then Newton steps on the exact cone
    # s(w) . u = -sin(psi_o) (the OSL scans the meridian instead: 8 model evaluations more per lobe)
    th = v["KC"].asin().clamp(lo + 0.01, hi - 0.01)
    target = psi_o_in.sin()
    for _ in range(BAND_CONE):
        g0 = _s_dot_u(on(th), u, eta) + target
        dg = (_s_dot_u(on(th + 0.01), u, eta) - _s_dot_u(on(th - 0.01), u, eta)) / 0.02
        step = (g0 / (dg.abs().max(1e-6) * (S(0.0).lt(dg) * 2.0 - 1.0))).clamp(-0.3, 0.3)
        th = (th - S(1e-6).lt(dg.abs()) * step).clamp(lo + 0.01, hi - 0.01)
    th_eevee = th
    for step in range(BAND_NEWTON):
        f0, fp, fm = model_log(on(th)), model_log(on(th + 0.01)), model_log(on(th - 0.01))
        c2 = (fp + fm - 2.0 * f0) / 1e-4
        move = ((fp - fm) / 0.02 / c2).clamp(-BAND_NEWTON_STEP, BAND_NEWTON_STEP)
        th = (th - c2.lt(0.0) * move).clamp(lo, hi)
        if step + 1 == BAND_NEWTON_EEVEE:
            th_eevee = th
    out = _ridge_lobe(b, v, on, model_log, th, rz, horizon=True)
    out.update({f"{key}E": value for key, value in _ridge_lobe(b, v, on, model_log, th_eevee, rz, horizon=False).items()})
    out["ThE"] = th_eevee
    return out


def _ridge_lobe(b, v, on, model_log, th, rz, horizon):
    """_lobe_body's lobe at the ridge point on(th) of the meridian: N, T, AlphaX, Model, and with
    ``horizon`` the horizon fit's HzX, HzY, HzT."""
    S = lambda value: Scalar(b, value)  # noqa: E731
    wo, u, eta, beta = v["Wo"], v["U"], v["Eta"], v["Beta"]
    ux, uy, uz = u.xyz()
    w = on(th)
    n_j = (w + wo).normalize()
    x, y, _ = w.xyz()
    s_z = (1.0 - (x * x + y * y) / (eta * eta)).max(1e-6).sqrt()
    k = uz / (eta * eta * s_z)
    g = Vec.of(b, ux / eta - k * x, uy / eta - k * y, 0.0)
    gp = g - w * g.dot(w)
    d = gp.normalize()
    t_j = w.cross(d).cross(n_j).normalize()
    l0 = model_log(w)
    valid = (1.0 - rz.lt(0.03)) * S(-60.0).lt(l0)
    sig = beta * (1.0 - _s_dot_u(w, u, eta).sq()).max(1e-4).sqrt() / gp.length().max(1e-4)
    wp = (w + d * sig).normalize()
    wm = (w - d * sig).normalize()
    wp = wp.where(S(0.005).lt(wp.xyz()[2]), w)
    wm = wm.where(S(0.005).lt(wm.xyz()[2]), w)
    hp, hm = (wp + wo).normalize(), (wm + wo).normalize()
    sxp = hp.dot(t_j) / hp.dot(n_j)
    sxm = hm.dot(t_j) / hm.dot(n_j)
    lr = (model_log(wp) - l0).max(-8.0) + (model_log(wm) - l0).max(-8.0)
    hq = ((w + d * 0.01).normalize() + wo).normalize()
    hr = ((w - d * 0.01).normalize() + wo).normalize()
    ds = (hq.dot(t_j) / hq.dot(n_j) - hr.dot(t_j) / hr.dot(n_j)) / 0.02
    s2 = sxp * sxp + sxm * sxm
    use = S(1e-12).lt(s2) * lr.lt(-1e-3)
    a_x = use.where((s2 / (-lr)).sqrt().clamp(1e-3, BAND_MAX_ALPHA),
                    (math.sqrt(2.0) * ds.abs() * sig).clamp(1e-3, BAND_MAX_ALPHA))
    fx, fy, fz = v["FX"], v["FY"], v["FZ"]
    world = lambda a: (fx * a.xyz()[0] + fy * a.xyz()[1] + fz * a.xyz()[2]).normalize()  # noqa: E731
    out = {"N": world(n_j), "T": world(t_j), "AlphaX": a_x, "Model": valid * l0.exp()}
    if not horizon:
        return out
    # Toward the horizon: the model at Q, halfway (in angle) from P to the horizon point below it, and Q's
    # half-vector slopes in the lobe's frame, for the lobe's widths (_band_lobes: the horizon fit).
    px_, py_, _ = w.xyz()
    q = (w + Vec.of(b, px_, py_, 0.0).normalize()).normalize()
    hq = (q + wo).normalize()
    hn = hq.dot(n_j)
    y_j = n_j.cross(t_j)
    reach_q = S(1e-3).lt(hn)
    out.update(HzX=(hq.dot(t_j) / hn.max(1e-3)).sq(), HzY=(hq.dot(y_j) / hn.max(1e-3)).sq(),
               HzT=reach_q * ((HORIZON_VIEW_END - wo.xyz()[2]) / (HORIZON_VIEW_END - HORIZON_VIEW)).clamp(0.0, 1.0)
               * (l0 - model_log(q)).max(0.0))
    return out


def _pair_body(b, v):
    """Cycles' Beckmann eval of lobe j (normal Nj, tangent Tj, widths AX, AY) at P_k, the mirror of wo
    about Nk (the ridge point whose half vector with wo is Nk): the OSL's beckmann_eval(); in any frame
    (world space here)."""
    S = lambda value: Scalar(b, value)  # noqa: E731
    n_k, n_j, t_j, wo = v["Nk"], v["Nj"], v["Tj"], v["Wo"]
    ax, ay = v["AX"], v["AY"]
    p_k = n_k * (2.0 * n_k.dot(wo)) - wo
    y_j = n_j.cross(t_j)
    cos_o = n_j.dot(wo)
    lam_o = _beckmann_lambda(ax, ay, wo.dot(t_j), wo.dot(y_j), cos_o)
    c_i = n_j.dot(p_k)
    lam_i = _beckmann_lambda(ax, ay, p_k.dot(t_j), p_k.dot(y_j), c_i)
    hn = n_k.dot(n_j)
    sx = n_k.dot(t_j) / hn
    sy = n_k.dot(y_j) / hn
    c4 = (1.0 / (1.0 + sx * sx + sy * sy)).sq()
    d_val = (-(sx * sx / (ax * ax) + sy * sy / (ay * ay))).exp() / (c4 * math.pi * ax * ay)
    facing = S(0.0).lt(c_i) * S(0.0).lt(cos_o)
    return {"L": facing * d_val * 0.25 / cos_o / (1.0 + lam_o + lam_i)}


_PAIR_IN = [("Nk", _V), ("Nj", _V), ("Tj", _V), ("Wo", _V), ("AX", _F), ("AY", _F)]


def _band_lobes(b, eta, beta, t_o, u, wo_l, nominal, frame, colour):
    """The fiber term: BAND_LOBES Beckmann lobes along the model's highlight band, as the OSL's
    FiberLobe 1 (comments there), in sub-groups (".Woodscan Band ..."), made to fit Cycles' SVM stack
    of 255 floats (docs/shaders.md): 5 lobes (the OSL: 7), each ridge started at the linearised cone's
    crossing of its meridian (BAND_CONE Newton steps on the exact cone, then BAND_NEWTON on the model;
    the OSL scans the meridian), and the weights by one multiplicative pass (the OSL: Gauss-Seidel
    sweeps). Vectors are in the sample frame; returns the shader sockets of their sum for Cycles and for
    EEVEE: EEVEE's lobes stop after BAND_NEWTON_EEVEE steps and have no horizon fit, the most EEVEE's
    uniform block holds. Both come from the same lobe group nodes: Blender 5.0 inlines, for Cycles,
    every node that any Material Output needs (the EEVEE one too), and a band of EEVEE's own cost
    Cycles about 2 s of sync per render (docs/shaders.md)."""
    lobe_group = subgroup(".Woodscan Band Lobe", VERSION,
                          [("Ph", _F), ("KC", _F), ("TAxis", _V), ("MX", _V), ("MY", _V), ("Wo", _V), ("FX", _V), ("FY", _V),
                           ("FZ", _V)]
                          + _MODEL_IN,
                          [("N", _V), ("T", _V), ("AlphaX", _F), ("Model", _F), ("HzX", _F), ("HzY", _F), ("HzT", _F),
                           ("NE", _V), ("TE", _V), ("AlphaXE", _F), ("ModelE", _F), ("ThE", _F)],
                          _lobe_body)
    S = lambda value: Scalar(b, value)  # noqa: E731
    ux, uy, uz = u.xyz()
    wo = Vec.of(b, *wo_l)
    psi_o = _s_dot_u(wo, u, eta).asin()
    wz0 = nominal.clamp(0.0, 89.0).f("RADIANS").cos()
    ct0 = (1.0 - (1.0 - wz0 * wz0) / (eta * eta)).sqrt()
    lin_b = wz0 / (eta * eta * ct0)
    lin_a = ct0 - lin_b * wz0
    tl = Vec.of(b, ux / eta, uy / eta, lin_b * uz)
    len_t = tl.length().max(1e-4)
    t_axis = tl * (1.0 / len_t)
    tz = t_axis.xyz()[2]
    k_c = ((-psi_o.sin() - lin_a * uz) / len_t).clamp(-0.999, 0.999)
    z_perp = Vec(b, (0.0, 0.0, 1.0)) - t_axis * tz
    z_len = z_perp.length()
    m_x = z_perp.normalize().where(S(1e-4).lt(z_len), (1.0, 0.0, 0.0))
    m_y = t_axis.cross(m_x)
    cos_lim = (0.02 - k_c * tz) / ((1.0 - k_c * k_c).sqrt() * z_len).max(1e-6)
    nb = BAND_LOBES
    ph_max = cos_lim.abs().lt(1.0).where(cos_lim.clamp(-1.0, 1.0).f("ARCCOSINE"),
                                         cos_lim.lt(-1.0).where(math.pi * (1.0 - 1.0 / nb), BAND_SPAN))
    fx, fy, fz = frame
    wo_world = (Vec(b, fx) * wo_l[0] + Vec(b, fy) * wo_l[1] + Vec(b, fz) * wo_l[2])
    common = dict(KC=k_c, TAxis=t_axis, MX=m_x, MY=m_y, Wo=wo, FX=fx, FY=fy, FZ=fz, U=u, PsiO=psi_o, Eta=eta, Beta=beta, To=t_o)
    # Cycles' SVM compiles every node whose inputs are ready, in id order: each lobe waits for the one
    # before by a zero made from its ridge angle after the EEVEE steps (not constant-folded; a value
    # only Cycles uses would pull the Cycles lobes into EEVEE's shader), so that lobes are not
    # computed side by side on the stack.
    lobes = []
    for j in range(nb):
        ph = ph_max * (2.0 * (j + 0.5) / nb - 1.0)
        lobes.append(call(b, lobe_group, Ph=ph if not lobes else ph + _zero(lobes[-1]["ThE"]), **common))
    return (_band_sum(b, lobes, wo_world, colour),
            _band_sum(b, [{key: lobe[f"{key}E"] for key in ("N", "T", "AlphaX", "Model")} for lobe in lobes],
                      wo_world, colour))


def _zero(x):
    """0 made from x, which Cycles cannot constant-fold: a dependency that orders its SVM compile."""
    return x.min(0.0).max(0.0)


def _band_sum(b, lobes, wo_world, colour):
    """The shader socket of the band's lobes ``lobes`` ({"N", "T", "AlphaX", "Model"} and, where the
    horizon fit applies, its "HzX", "HzY", "HzT"), their weights solved (_band_lobes)."""
    S = lambda value: Scalar(b, value)  # noqa: E731
    nb = len(lobes)
    pair_group = subgroup(".Woodscan Band Pair", VERSION, _PAIR_IN, [("L", _F)], _pair_body)
    nrm, tng, axs, mods = ([lobe[k] for lobe in lobes] for k in ("N", "T", "AlphaX", "Model"))
    ays = []
    for j in range(nb):
        y_j = tng[j].cross(nrm[j]) * -1.0  # N x T, not the node the Beckmann evals share (Cycles merges equal nodes)
        reach = None
        for k in (j - 1, j + 1):
            if 0 <= k < nb:
                r = (nrm[k].dot(y_j) / nrm[k].dot(nrm[j]).max(1e-3)).abs()
                reach = r if reach is None else reach.max(r)
        ays.append(S(1.0) if reach is None else (BAND_OVERLAP * reach).max(axs[j]).min(BAND_MAX_ALPHA))
    # The horizon fit: a lobe's Beckmann tail does not fall with T(wi) wi_z as the model does, and at
    # grazing views and lights it lit the terminator where the model is dark (fireflies at silhouettes).
    # Where the lobe at Q (halfway from its ridge point to the horizon) is brighter than the model's
    # falloff from P to Q, the width on Q's side (across or along, whichever Q lies more on) narrows
    # until they agree: sx^2 / ax^2 + sy^2 / ay^2 = ln(model(P) / model(Q)). Only at grazing views
    # (wo_z below HORIZON_VIEW, fading out by HORIZON_VIEW_END), where silhouettes and bevels see view and
    # light near the horizon together: at steeper views the narrowed lobes leave gaps along the band
    # (the rig's view: orbit rel RMSE 0.04 -> 0.14, docs/shaders.md).
    for j, lobe in enumerate(lobes if "HzX" in lobes[0] else ()):
        hzx, hzy, hzt = lobe["HzX"], lobe["HzY"], lobe["HzT"]
        ex, ey = hzx / (axs[j] * axs[j]), hzy / (ays[j] * ays[j])
        short = (ex + ey).lt(hzt)
        along = short * (1.0 - ey.lt(ex))
        across = short - along
        ay_fit = (hzy / (hzt - ex).max(1e-9)).sqrt().max(1e-3)
        ax_fit = (hzx / (hzt - ey).max(1e-9)).sqrt().max(1e-3)
        axs[j], ays[j] = across.where(ax_fit, axs[j]), along.where(ay_fit, ays[j])
    # The weights: w0_j exact for lobe j alone, then one multiplicative pass, w_k = w0_k m_k / S_k with
    # S_k = sum_j w0_j B_j(P_k) over |j - k| <= BAND_REACH (B_j: lobe j's Beckmann eval, P_k: ridge point k). Cycles' SVM stack holds
    # 255 floats, so the sums go column by column (lobe j's frame values die with its column) and the
    # matrix is never held; a zero made from w0_j keeps Cycles from merging the evals' per-ridge-point
    # nodes across columns, which would keep them alive from the first column to the last.

    def pair(j, n_k):
        """Lobe j's Beckmann eval at the ridge point whose half vector with wo is n_k."""
        return call(b, pair_group, Nk=n_k, Nj=nrm[j], Tj=tng[j], Wo=wo_world, AX=axs[j], AY=ays[j])["L"]

    w0, sums = [None] * nb, [None] * nb
    for j in range(nb):
        b_jj = pair(j, nrm[j])
        w0[j] = S(1e-8).lt(b_jj) * mods[j] / b_jj.max(1e-8)  # 0 where the lobe cannot reach its own point
        one_j = 1.0 + _zero(w0[j])  # a Scale by it, not an Add of a float to a vector: Cycles' conversion
        # nodes come last in its compile order, and all that hangs on them would wait for them
        for k in range(max(j - BAND_REACH, 0), min(j + BAND_REACH + 1, nb)):
            term = w0[j] * (b_jj if k == j else pair(j, nrm[k] * one_j))
            sums[k] = term if sums[k] is None else sums[k] + term
    # Cycles compiles a closure's inputs as it reaches the closure: were lobe 1's weight to need only
    # S_1, the other sums (and every column's frame values) would wait for lobe 2's closure.
    z_all = _zero(sum(sums[1:], sums[0]))
    wts = [w0[k] * mods[k] / (sums[k] + z_all).max(1e-30) for k in range(nb)]
    total = None
    for j in range(nb):
        glossy = b.node("ShaderNodeBsdfGlossy", distribution="BECKMANN")
        # Glossy (Cycles SVM): alpha along Tangent = r^2 (1 - A), across = r^2 / (1 - A).
        b.link((axs[j] * ays[j]).sqrt().sqrt().v, glossy.inputs["Roughness"])
        # negative anisotropy (Cycles): alpha along Tangent = r^2 / (1 + A), across = r^2 (1 + A)
        ratio = (axs[j] / ays[j]).sqrt()
        b.link(ratio.lt(1.0).where(1.0 - ratio, 1.0 / ratio - 1.0).clamp(-0.99, 0.99).v, glossy.inputs["Anisotropy"])
        b.link(tng[j].v, glossy.inputs["Tangent"])
        b.link(nrm[j].v, glossy.inputs["Normal"])
        b.link(b.scale(colour, wts[j].v), glossy.inputs["Color"])
        total = _add_shader(b, total, glossy.outputs[0])
    return total


def _add_shader(b, total, shader):
    """total + shader by an Add Shader node (total None: shader itself)."""
    if total is None:
        return shader
    add = b.node("ShaderNodeAddShader")
    b.link(total, add.inputs[0])
    b.link(shader, add.inputs[1])
    return add.outputs[0]


def build_node_group():
    """The node group "Woodscan Wood BSDF" (built once; later calls return it)."""
    group, current = versioned_group(NODE_GROUP_NAME, VERSION)
    if current:
        return group
    _new_socket(group, "Diffuse", "INPUT", "NodeSocketColor", (0.4, 0.25, 0.12, 1.0))
    _new_socket(group, "Fiber Color", "INPUT", "NodeSocketColor", (0.2, 0.14, 0.08, 1.0))
    _new_socket(group, "Fiber Direction", "INPUT", "NodeSocketVector", (1.0, 0.0, 0.0))
    _new_socket(group, "Highlight Width", "INPUT", "NodeSocketFloat", 0.1, 0.001, 1.0)
    _new_socket(group, "IOR", "INPUT", "NodeSocketFloat", 1.55, 1.0001, 3.0)
    _new_socket(group, "Coat Roughness", "INPUT", "NodeSocketFloat", COAT_ROUGHNESS, 0.0, 1.0,
                "Principled's convention: GGX alpha = roughness^2")
    _new_socket(group, "Coat Weight", "INPUT", "NodeSocketFloat", 1.0, 0.0, 10.0)
    _new_socket(group, "Fiber Gain", "INPUT", "NodeSocketFloat", 1.0, 0.0, 100.0)
    _new_socket(group, "Diffuse Gain", "INPUT", "NodeSocketFloat", 1.0, 0.0, 100.0)
    _new_socket(group, "Nominal Incidence", "INPUT", "NodeSocketFloat", 60.0, 0.0, 89.0)
    _new_socket(group, "Tangent", "INPUT", "NodeSocketVector", (0.0, 0.0, 0.0), description=(
        "The scan's +x on the surface (Woodscan Mapping's Tangent); unlinked: the UV map's tangent"))
    _new_socket(group, "Normal", "INPUT", "NodeSocketVector", (0.0, 0.0, 0.0), description=(
        "Shading normal (Woodscan Tile Blend's, with the normal map); unlinked: the surface's"))
    _new_socket(group, "BSDF", "OUTPUT", "NodeSocketShader")
    _new_socket(group, "EEVEE BSDF", "OUTPUT", "NodeSocketShader")  # diffuse with <T>: EEVEE has no Toon BSDF

    b = NodeBuilder(group)
    inputs = b.node("NodeGroupInput")
    inputs.location = (-300, 0)
    outputs = b.node("NodeGroupOutput")
    outputs.location = (4200, 0)
    src = inputs.outputs
    eta = b.math("MAXIMUM", src["IOR"], 1.0001)

    # UV tangent frame (docs/spec.md section 1): x = +U, y = +V, z = shading normal.
    geometry = b.node("ShaderNodeNewGeometry")
    tangent = b.node("ShaderNodeTangent", direction_type="UV_MAP")
    linked = [Scalar(b, b.vmath("LENGTH", src[name], output=1)).f("GREATER_THAN", 0.5) for name in ("Normal", "Tangent")]
    normal = b.vmath("NORMALIZE", b.vmath("ADD", b.scale(src["Normal"], linked[0].v),
                                          b.scale(geometry.outputs["Normal"], (1.0 - linked[0]).v)))
    raw_t = b.vmath("ADD", b.scale(src["Tangent"], linked[1].v), b.scale(tangent.outputs["Tangent"], (1.0 - linked[1]).v))
    frame_x = b.vmath("NORMALIZE", b.vmath("SUBTRACT", raw_t, b.scale(normal, b.dot(raw_t, normal))))
    frame_y = b.vmath("CROSS_PRODUCT", normal, frame_x)
    wo_world = geometry.outputs["Incoming"]
    wo_x, wo_y = b.dot(wo_world, frame_x), b.dot(wo_world, frame_y)
    wo_z = b.math("MAXIMUM", b.dot(wo_world, normal), 1e-4)
    u = b.vmath("NORMALIZE", src["Fiber Direction"])
    u_x, u_y, u_z = b.separate(u)
    beta = b.math("MAXIMUM", src["Highlight Width"], 1e-3)

    # <T>: mean transmittance (quadratic fit in ior); T(wo) = 1 - Fresnel(view), from the clamped
    # cosine as in the OSL (the Fresnel node is not 0 where the shading normal faces away from the
    # view, at smooth-shaded silhouettes; it still tints the coat).
    S = lambda value: Scalar(b, value)  # noqa: E731
    c2, c1, c0 = _mean_transmittance_fit()
    t_mean = b.add(b.mul(b.add(b.mul(eta, c2), c1), eta), c0)
    fresnel = b.node("ShaderNodeFresnel")
    b.link(eta, fresnel.inputs["IOR"])
    t_o = _fresnel_t(Scalar(b, wo_z), Scalar(b, eta)).v

    # Diffuse for EEVEE: T(wi) replaced by its mean <T>.
    diffuse_bsdf = b.node("ShaderNodeBsdfDiffuse")
    diffuse_scale = b.mul(b.mul(src["Diffuse Gain"], t_mean), t_o)
    b.link(b.scale(src["Diffuse"], diffuse_scale), diffuse_bsdf.inputs["Color"])
    b.link(normal, diffuse_bsdf.inputs["Normal"])
    # Diffuse for Cycles: T(wi) wi_z / pi from Toon BSDFs (a toon's eval is intensity(angle) / (2 pi
    # (1 - cos(size + smooth))), intensity 1 inside size, linear to 0 over smooth, no cosine factor): one
    # ramp per segment of TOON_NODES, weighted by the drop of F = T(cos) cos over the segment, so their sum
    # is F piecewise linear in the angle (within 1.3% below 70 deg; above 1x the model up to 1.9x at 85 deg,
    # where F is 0.02). The OSL uses diffuse_ramp, which SVM lacks.
    angles = [math.radians(a) for a in TOON_NODES]
    drops = [_fresnel_t(S(math.cos(a)), S(eta)) * math.cos(a) for a in angles[:-1]] + [0.0]
    body_cycles = None
    for j in range(len(angles) - 1):
        toon = b.node("ShaderNodeBsdfToon", component="DIFFUSE")
        toon.inputs["Size"].default_value = angles[j] / (math.pi / 2)
        toon.inputs["Smooth"].default_value = (angles[j + 1] - angles[j]) / (math.pi / 2)
        weight = (S(drops[j]) - drops[j + 1]) * (2.0 * (1.0 - math.cos(angles[j + 1])))
        b.link(b.scale(src["Diffuse"], b.mul(b.mul(src["Diffuse Gain"], t_o), weight.v)), toon.inputs["Color"])
        b.link(normal, toon.inputs["Normal"])
        body_cycles = _add_shader(b, body_cycles, toon.outputs[0])

    # Fiber: Beckmann lobes (Glossy BSDFs) along the highlight band, as woodscan_wood.osl's
    # FiberLobe 1 (comments there), in the sample frame (x = +U, y = +V, z = N).
    band = (S(eta), S(beta), S(t_o), Vec(b, u), (S(wo_x), S(wo_y), S(b.dot(wo_world, normal))), S(src["Nominal Incidence"]),
            (frame_x, frame_y, normal), b.scale(src["Fiber Color"], src["Fiber Gain"]))
    fiber_out, fiber_eevee = _band_lobes(b, *band)

    # Clear coat: GGX with the dielectric Fresnel at the half vector, as the OSL's dielectric_bsdf: a
    # Principled BSDF with a black base (no diffuse, no metal, no transmission: its specular layer alone),
    # GGX, roughness "Coat Roughness" (alpha = r^2), IOR eta. Weights up to 1 by a Mix Shader (exact);
    # above 1 the excess by a Glossy tinted with Fresnel at the view (grazing views: too bright).
    coat_bsdf = b.node("ShaderNodeBsdfPrincipled", distribution="GGX")
    coat_bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    b.link(src["Coat Roughness"], coat_bsdf.inputs["Roughness"])
    b.link(eta, coat_bsdf.inputs["IOR"])
    b.link(normal, coat_bsdf.inputs["Normal"])
    coat_mix = b.node("ShaderNodeMixShader")
    b.link(b.clamp(src["Coat Weight"], 0.0, 1.0), coat_mix.inputs["Fac"])
    b.link(coat_bsdf.outputs[0], coat_mix.inputs[2])
    glossy = b.node("ShaderNodeBsdfGlossy", distribution="GGX")
    b.link(src["Coat Roughness"], glossy.inputs["Roughness"])  # Cycles' Glossy: alpha = roughness^2
    b.link(normal, glossy.inputs["Normal"])
    b.link(normal, fresnel.inputs["Normal"])
    excess = b.math("MAXIMUM", b.sub(src["Coat Weight"], 1.0), 0.0)
    b.link(b.scale(b.combine(1.0, 1.0, 1.0), b.mul(excess, fresnel.outputs[0])), glossy.inputs["Color"])
    coat = b.node("ShaderNodeAddShader")
    b.link(coat_mix.outputs[0], coat.inputs[0])
    b.link(glossy.outputs[0], coat.inputs[1])

    for diffuse_out, fiber, out_name in ((body_cycles, fiber_out, "BSDF"), (diffuse_bsdf.outputs[0], fiber_eevee, "EEVEE BSDF")):
        body = b.node("ShaderNodeAddShader")
        b.link(diffuse_out, body.inputs[0])
        b.link(fiber, body.inputs[1])
        total = b.node("ShaderNodeAddShader")
        b.link(body.outputs[0], total.inputs[0])
        b.link(coat.outputs[0], total.inputs[1])
        b.link(total.outputs[0], outputs.inputs[out_name])
    return group
