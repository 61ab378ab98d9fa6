"""The node group "Woodscan Wood BSDF": the artist wood BSDF of ``osl/woodscan_wood.osl``
from stock nodes, for Cycles and EEVEE (design: docs/shaders.md).

The fiber lobe is the OSL's, transcribed with :mod:`shaders.node_builder`;
the comments of the OSL explain each step.
"""
from __future__ import annotations

import math

import bpy

from .node_builder import NodeBuilder, Scalar, new_socket as _new_socket

NODE_GROUP_NAME = "Woodscan Wood BSDF"
# Largest tilt (radians) of the fiber lobe's normal N' (the OSL's MaxTilt).
MAX_TILT = 0.6
# Angles (degrees from the normal) of the Toon BSDF segments that make the Cycles diffuse.
TOON_NODES = (0, 20, 40, 55, 65, 75, 82, 90)
VERSION = 9
# cos(view) range over which the fiber lobe's 4x allowance over the model at Q fades in (OSL GrazingView).
GRAZING_VIEW = (0.3, 0.6)
# fiber_peak(): T(wi) wi_z allowed up to this factor over the model's, below T(1): the OSL's PeakMargin 1.5
# over 0.88, as the node group's coarser scan (steps of beta) may fall 12% below the top.
PEAK_MARGIN = 1.7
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


def _psi(w_e, w_b, u_xy, u_z, eta):
    """asin(s(w) . u) in the (e, b, z) frame, u = (u_xy, 0, u_z); s(w) needs only w_e and w_b."""
    s_z = (1.0 - (w_e * w_e + w_b * w_b) / (eta * eta)).max(0.0).sqrt()
    return (w_e * u_xy / eta + s_z * u_z).asin()


def _ring_logs(w, wo, u_xy, u_z, eta, psi_o, beta, tilt_c, tilt_s, alpha_y):
    """As ring_logs() in osl/woodscan_wood.osl: (-sx^2, rest, target) at w = (e, b, z)."""
    psi_w = _psi(w[0], w[1], u_xy, u_z, eta)
    psi_h = psi_o + psi_w
    target = -(psi_h * psi_h) / (2.0 * beta * beta) - 2.0 * (0.5 * (psi_o - psi_w)).cos().log()
    h_e, h_b, h_z = w[0] + wo[0], w[1] + wo[1], w[2] + wo[2]
    hn = h_z * tilt_c + h_e * tilt_s
    sx = (h_e * tilt_c - h_z * tilt_s) / hn
    sy = h_b / hn
    rest = -(sy * sy) / (alpha_y * alpha_y) + 2.0 * (1.0 + sx * sx + sy * sy).log()
    return -(sx * sx), rest, target


def _fiber_peak(psi_o, u_z, eta, beta):
    """As fiber_peak() in the OSL (ExactPeak): the model's largest g / cos^2(psi_d / 2) T(wi) wi_z
    over wi, T(wi) wi_z at the wi nearest the normal on each psi_i's cone, psi_i scanned over
    +-4 beta of the Gaussian's top in steps of beta (the OSL: beta / 2; nodes are slow to build: the
    scan may fall 12% below the top, exp(-1/8)); T(wi) wi_z allowed up to PEAK_MARGIN times, below T(1)."""
    theta_u = u_z.clamp(-1.0, 1.0).f("ARCCOSINE")
    theta_c = (1.0 / eta).asin()
    psi_lo = math.pi / 2 - (theta_u + theta_c).min(math.pi)
    psi_hi = math.pi / 2 - (theta_u - theta_c).max(0.0)
    psi_star = (-psi_o).max(psi_lo).min(psi_hi)
    t_top = _fresnel_t(Scalar(psi_o.b, 1.0), eta)
    peak = None
    for k in range(-4, 5):
        psi_i = (psi_star + k * beta).max(psi_lo).min(psi_hi)
        psi_h = psi_o + psi_i
        c = (0.5 * (psi_o - psi_i)).cos()
        sg = eta * (theta_u - (math.pi / 2 - psi_i)).abs().min(theta_c).sin()
        wz = (1.0 - sg * sg).max(0.0).sqrt()
        t_wz = (PEAK_MARGIN * _fresnel_t(wz, eta) * wz).min(t_top)
        value = (t_wz * (-(psi_h * psi_h) / (2.0 * beta * beta)).exp()
                 / (beta * math.sqrt(2 * math.pi) * c * c))
        peak = value if peak is None else peak.max(value)
    return peak


def _beckmann_peak_factor(alpha):
    """As beckmann_peak_factor() in the OSL: max of D(h) pi alpha_x alpha_y."""
    a2 = alpha * alpha
    return a2.f("GREATER_THAN", 0.5).where(4.0 * a2 * a2 * (-(2.0 * a2 - 1.0) / a2).exp(), 1.0)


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


def build_node_group():
    """The node group "Woodscan Wood BSDF" (built once; later calls return it)."""
    group = bpy.data.node_groups.get(NODE_GROUP_NAME)
    if group is not None and group.get("woodscan_version") == VERSION:
        return group
    if group is None:
        group = bpy.data.node_groups.new(NODE_GROUP_NAME, "ShaderNodeTree")
    group.nodes.clear()
    group.interface.clear()
    group["woodscan_version"] = VERSION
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
        if body_cycles is None:
            body_cycles = toon.outputs[0]
        else:
            add = b.node("ShaderNodeAddShader")
            b.link(body_cycles, add.inputs[0])
            b.link(toon.outputs[0], add.inputs[1])
            body_cycles = add.outputs[0]

    # Fiber lobe: anisotropic Beckmann (Glossy BSDF), as woodscan_wood.osl (comments there),
    # in the (e, b, z) frame: e = fiber azimuth, b = N x e, z = N.
    eta_s, beta_s, t_o_s = S(eta), S(beta), S(t_o)
    u_xy = (S(u_x) * u_x + S(u_y) * u_y).sqrt()
    u_zs = S(u_z)
    e_world = b.vmath("NORMALIZE", b.vmath("ADD", b.vmath("ADD", b.scale(frame_x, u_x), b.scale(frame_y, u_y)),
                                           b.scale(frame_x, 1e-5)))
    b_world = b.vmath("CROSS_PRODUCT", normal, e_world)
    wo_e, wo_b, wo_zs = S(b.dot(wo_world, e_world)), S(b.dot(wo_world, b_world)), S(wo_z)
    wo_l = (wo_e, wo_b, wo_zs)
    wz0 = S(src["Nominal Incidence"]).clamp(0.0, 89.0).f("RADIANS").cos()
    s0 = (1.0 - wz0 * wz0).sqrt()
    ct0 = (1.0 - (1.0 - wz0 * wz0) / (eta_s * eta_s)).sqrt()
    lin_b = wz0 / (eta_s * eta_s * ct0)
    lin_a = ct0 - lin_b * wz0
    psi_o = _psi(wo_e, wo_b, u_xy, u_zs, eta_s)
    tl_e = (u_xy / eta_s).max(1e-4)
    k_hl = -psi_o.sin() - lin_a * u_zs
    p_e = (k_hl - lin_b * u_zs * wz0) / tl_e
    tilt = (p_e + wo_e).f("ARCTAN2", wz0 + wo_zs).clamp(-MAX_TILT, MAX_TILT)
    q_e = p_e.max(-s0).min(s0)
    q_b = (s0 * s0 - q_e * q_e).max(0.0).sqrt()
    psi_q = _psi(q_e, q_b, u_xy, u_zs, eta_s)
    psi_hq = psi_o + psi_q
    cos_hd = (0.5 * (psi_o - psi_q)).cos()
    t_q = _fresnel_t(wz0, eta_s)
    target_q = (t_q * t_o_s * (-(psi_hq * psi_hq) / (2.0 * beta_s * beta_s)).exp()
                / (beta_s * math.sqrt(2 * math.pi) * cos_hd * cos_hd) * wz0)
    h_e, h_b, h_z = q_e + wo_e, q_b + wo_b, wz0 + wo_zs
    phi_q = q_b.f("ARCTAN2", q_e)
    d_phi = (beta_s * eta_s / (u_xy * s0).max(1e-3)).clamp(0.02, 0.6)

    def fit_lobe(tilt):
        """Widths at this tilt of N' and the Newton step of the tilt (fit_lobe() in the OSL)."""
        tc, ts = tilt.cos(), tilt.sin()
        hq_n = h_z * tc + h_e * ts
        sx_q = (h_e * tc - h_z * ts) / hq_n
        sy_q = h_b / hq_n
        dphi = h_z / (h_e * h_e + h_z * h_z)
        dpsi = (u_xy / eta_s) / psi_q.cos().max(1e-3)
        ratio = dphi / dpsi.max(1e-4)
        small = psi_hq.abs().lt(1e-3)
        ratio_t = small.where(ratio, sx_q * (1.0 + sx_q * sx_q) / (small.where(1.0, psi_hq)))
        alpha_x = (beta_s * (2.0 * ratio_t.max(0.25 * ratio) * ratio).sqrt()).clamp(1e-3, 1.0)
        # alpha_y from the fall-off between Q and R, the mirror of wo about N'.
        won = wo_zs * tc + wo_e * ts
        r_e, r_b, r_zr = 2.0 * won * ts - wo_e, -wo_b, 2.0 * won * tc - wo_zs
        r_z = r_zr.max(1e-3)
        psi_r = _psi(r_e, r_b, u_xy, u_zs, eta_s)
        cos_hr = (0.5 * (psi_o - psi_r)).cos()
        f_q = t_q * wz0 / (cos_hd * cos_hd)
        f_r = _fresnel_t(r_z, eta_s) * r_z / (cos_hr * cos_hr)
        cq4 = (1.0 / (1.0 + sx_q * sx_q + sy_q * sy_q)).sq()
        rho = f_q / f_r.max(1e-6) * cq4
        alpha_y_fit = (sy_q.abs() / (-(rho.min(0.999).log())).sqrt()).max(alpha_x).min(1.0)
        alpha_y = rho.lt(0.999).where(alpha_y_fit, 1.0)
        # alpha_x: log-curvature along the ring equal to the model's (reachable highlights).
        logs = []
        for sign in (0.0, -1.0, 1.0):
            phi = phi_q + sign * d_phi
            w = (s0 * phi.cos(), s0 * phi.sin(), wz0)
            logs.append(_ring_logs(w, wo_l, u_xy, u_zs, eta_s, psi_o, beta_s, tc, ts, alpha_y))
        c_sx = logs[1][0] + logs[2][0] - 2.0 * logs[0][0]
        c_left = (logs[1][2] + logs[2][2] - 2.0 * logs[0][2]) - (logs[1][1] + logs[2][1] - 2.0 * logs[0][1])
        use = p_e.abs().lt(s0) * c_sx.lt(-1e-7) * c_left.lt(-1e-7)
        alpha_x = use.where((c_sx / use.where(c_left, -1.0)).max(0.0).sqrt().clamp(1e-3, 1.0), alpha_x)
        # Newton step on the tilt for the log-slope along the ring at Q (OSL comments).
        s_lobe = (logs[2][0] - logs[1][0]) / (alpha_x * alpha_x) + (logs[2][1] - logs[1][1])
        s_tgt = logs[2][2] - logs[1][2]
        da_h = -q_b * h_z / (h_e * h_e + h_z * h_z) * 2.0 * d_phi
        step = ((s_tgt - s_lobe) * alpha_x * alpha_x / (-2.0 * da_h.abs().max(1e-6))).clamp(-0.1, 0.1)  # da_h < 0
        return alpha_x, alpha_y, step

    # Pass 1: zero set through Q, widths; pass 2: N' re-tilted so that the log-slope at Q
    # matches too, widths of pass 1 kept (reachable highlights with +-2 sigma on one side
    # of e; elsewhere the tilt of pass 1).
    alpha_x, alpha_y, step = fit_lobe(tilt)
    separated = (2.0 * d_phi).lt(phi_q) * phi_q.lt(math.pi - 2.0 * d_phi) * p_e.abs().lt(s0)
    tilt = (tilt + separated * step).clamp(-MAX_TILT, MAX_TILT)
    tc, ts = tilt.cos(), tilt.sin()
    won = wo_zs * tc + wo_e * ts
    hq_n = h_z * tc + h_e * ts
    sx_q = (h_e * tc - h_z * ts) / hq_n
    sy_q = h_b / hq_n
    cq4 = (1.0 / (1.0 + sx_q * sx_q + sy_q * sy_q)).sq()
    # Cycles' Beckmann eval at Q, and the weight that makes the lobe exact there.
    cos_nv = won.max(1e-4)
    d_q = ((-(sx_q * sx_q / (alpha_x * alpha_x) + sy_q * sy_q / (alpha_y * alpha_y))).exp()
           / (cq4 * math.pi * alpha_x * alpha_y))
    lam_o = _beckmann_lambda(alpha_x, alpha_y, wo_e * tc - wo_zs * ts, wo_b, cos_nv)
    lam_q = _beckmann_lambda(alpha_x, alpha_y, q_e * tc - wz0 * ts, q_b, wz0 * tc + q_e * ts)
    eval_q = d_q * 0.25 / cos_nv / (1.0 + lam_o + lam_q)
    weight = target_q / eval_q.max(1e-12)
    # Bounded at grazing (BoundLobe in the OSL, comments there): the lobe's peak capped at the
    # model's largest fiber value over wi and, where R (the lobe's peak direction) is low, at the
    # model's ridge at R; where R is higher at 4x the model at Q.
    peak_eval = (0.25 * _beckmann_peak_factor(alpha_x.max(alpha_y))
                 / (math.pi * alpha_x * alpha_y * cos_nv * (1.0 + lam_o)))
    r_e, r_b, r_z = 2.0 * won * ts - wo_e, -wo_b, (2.0 * won * tc - wo_zs).clamp(0.0, 1.0)
    cos_hr = (0.5 * (psi_o - _psi(r_e, r_b, u_xy, u_zs, eta_s))).cos()
    ridge = _fresnel_t(r_z, eta_s) * r_z / (cos_hr * cos_hr * beta_s * math.sqrt(2 * math.pi))
    high = ((r_z - 0.15) / 0.2).clamp(0.0, 1.0)
    view = ((wo_zs - GRAZING_VIEW[0]) / (GRAZING_VIEW[1] - GRAZING_VIEW[0])).clamp(0.0, 1.0)
    over = 1.0 + 3.0 * (view * view * (3.0 - 2.0 * view))
    allowed = ridge.max(high * high * (3.0 - 2.0 * high) * over * target_q / t_o_s.max(1e-6))
    weight = weight.min(t_o_s * _fiber_peak(psi_o, u_zs, eta_s, beta_s).min(allowed) / peak_eval)
    n_prime = b.vmath("NORMALIZE", b.vmath("ADD", b.scale(normal, tc.v), b.scale(e_world, ts.v)))
    fiber = b.node("ShaderNodeBsdfGlossy", distribution="BECKMANN")
    # Glossy (Cycles SVM): alpha along Tangent = r^2 (1 - A), across = r^2 / (1 - A).
    t_prime = b.vmath("NORMALIZE", b.vmath("SUBTRACT", b.scale(e_world, tc.v), b.scale(normal, ts.v)))
    b.link((alpha_x * alpha_y).sqrt().sqrt().v, fiber.inputs["Roughness"])
    b.link((1.0 - (alpha_x / alpha_y).sqrt()).clamp(0.0, 0.99).v, fiber.inputs["Anisotropy"])
    b.link(t_prime, fiber.inputs["Tangent"])
    b.link(n_prime, fiber.inputs["Normal"])
    b.link(b.scale(b.scale(src["Fiber Color"], src["Fiber Gain"]), weight.v), fiber.inputs["Color"])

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

    for diffuse_out, out_name in ((body_cycles, "BSDF"), (diffuse_bsdf.outputs[0], "EEVEE BSDF")):
        body = b.node("ShaderNodeAddShader")
        b.link(diffuse_out, body.inputs[0])
        b.link(fiber.outputs[0], body.inputs[1])
        total = b.node("ShaderNodeAddShader")
        b.link(body.outputs[0], total.inputs[0])
        b.link(coat.outputs[0], total.inputs[1])
        b.link(total.outputs[0], outputs.inputs[out_name])
    return group
