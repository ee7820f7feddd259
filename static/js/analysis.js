// Numerics of the analysis plots, evaluated in the browser from the stored results (SI in, SI out):
// the creep models (app/analysis/creep.py sls_compliance, burgers_compliance, prony_compliance),
// log-spaced grids, the fibril elongation X = x_p − F/K_c and a DMA point's fitted loop.

/** 1/v, or 0 for an infinite modulus or viscosity (the analysis stores those as null). */
function inv(v) {
  return v === null || v === undefined || !(v > 0) ? 0 : 1 / v;
}

/** 1 − e^{−x}, accurate for small x. */
function oneMinusExp(x) {
  return -Math.expm1(-x);
}

/** Standard linear solid J(t) = 1/E1 + (1/E2)(1 − e^{−t/τ}) [1/Pa] from the stored parameters (Pa, s). */
export function slsCompliance(t, p) {
  const j0 = inv(p.e1_pa);
  const j1 = inv(p.e2_pa);
  return t.map((ti) => j0 + j1 * oneMinusExp(ti / p.tau_s));
}

/** Burgers J(t) = 1/E1 + t/η1 + (1/E2)(1 − e^{−t/τ2}) [1/Pa] from the stored parameters (Pa, Pa·s, s). */
export function burgersCompliance(t, p) {
  const j0 = inv(p.e1_pa);
  const flow = inv(p.eta1_pa_s);
  const j2 = inv(p.e2_pa);
  return t.map((ti) => j0 + flow * ti + j2 * oneMinusExp(ti / p.tau2_s));
}

/** Prony J(t) = J0 + Σ J_i (1 − e^{−t/τ_i}) + t/η [1/Pa] from a stored Prony fit. */
export function pronyCompliance(t, fit) {
  const flow = inv(fit.flow_viscosity_pa_s);
  return t.map((ti) => {
    let j = fit.j0_per_pa + flow * ti;
    fit.tau_s.forEach((tau, i) => {
      j += fit.compliance_per_pa[i] * oneMinusExp(ti / tau);
    });
    return j;
  });
}

/** J(t) [1/Pa] of one stored creep fit ("sls", "burgers" or "prony"). */
export function fitCompliance(model, fit, t) {
  if (model === "sls") return slsCompliance(t, fit.parameters);
  if (model === "burgers") return burgersCompliance(t, fit.parameters);
  return pronyCompliance(t, fit);
}

/** Coefficient of determination of `yhat` against `y`, as the analysis computes it. */
export function rSquared(y, yhat) {
  const mean = y.reduce((a, b) => a + b, 0) / y.length;
  let ssRes = 0;
  let ssTot = 0;
  y.forEach((v, i) => {
    ssRes += (v - yhat[i]) ** 2;
    ssTot += (v - mean) ** 2;
  });
  return ssTot > 0 ? 1 - ssRes / ssTot : NaN;
}

/** n log-spaced values from a to b (a, b > 0). */
export function logspace(a, b, n) {
  const la = Math.log10(a);
  const lb = Math.log10(b);
  return Array.from({ length: n }, (_, i) => 10 ** (la + ((lb - la) * i) / Math.max(1, n - 1)));
}

/** Fibril elongation X = x_p − F/K_c [µm] from x_p [µm], F [µN] and K_c [N/m] (µN/(N/m) = µm). */
export function elongationUm(xpUm, fUn, kcNPerM) {
  return xpUm.map((x, i) => x - fUn[i] / kcNPerM);
}

/**
 * Index range [i0, i1) of the ticks the DMA analysis fitted: t0 − dt/2 ≤ t < t1 − dt/2
 * (app/analysis/dma.py analyze_window), for times t [s] in increasing order.
 */
export function windowRange(t, t0, t1) {
  const dt = t.length > 1 ? (t[t.length - 1] - t[0]) / (t.length - 1) : 0;
  let i0 = 0;
  while (i0 < t.length && t[i0] < t0 - 0.5 * dt) i0++;
  let i1 = i0;
  while (i1 < t.length && t[i1] < t1 - 0.5 * dt) i1++;
  return [i0, i1];
}

/**
 * The loop of a DMA point's fitted sines, X = X_m + X_a sin θ, F = F_m + F_a sin(θ + δ), as
 * [X [µm] relative to the record's first sample, F [µN]] with `n` points (drift left out).
 */
export function fittedLoop(point, areaM2, lengthM, n = 120) {
  const xm = point.strain_mean * lengthM * 1e6;
  const fm = point.stress_mean_pa * areaM2 * 1e6;
  const xa = point.elongation_amplitude_m * 1e6;
  const fa = point.force_amplitude_n * 1e6;
  const x = [];
  const f = [];
  for (let i = 0; i <= n; i++) {
    const th = (2 * Math.PI * i) / n;
    x.push(xm + xa * Math.sin(th));
    f.push(fm + fa * Math.sin(th + point.phase_rad));
  }
  return [x, f];
}
