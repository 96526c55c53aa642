// CPU kernel of the particle-particle pass of one DEM step, called from JAX through the XLA FFI.
//
// It evaluates, for every slot (i, j) of the pair list, the same laws as the pure-JAX reference
// (`jaxdem.contact.geometry.sphere_sphere`, `mixing.mix_particle_particle` and
// `model.evaluate`, whose docstrings cite the equations) and sums the forces and torques on the
// particles. The JAX path stays the reference: it is used on other devices, for derivatives, and
// for the law options this kernel does not implement; tests compare both on random pair sets.
//
// Types: P is the type of the particle arrays and of the contact geometry, Q the type of the law
// arithmetic and of the per-contact history. (float, float) and (double, double) mirror the
// float32 and float64 modes; (double, float) is the mixed mode: the overlap, which at rest is
// far below float32's resolution of a coordinate, comes from float64 positions, the laws run in
// float32.
//
// Parallel over slots: each thread sums into its own force buffer, and the buffers are added in
// a fixed order, so a result does not depend on scheduling.

#include <algorithm>
#include <atomic>
#include <memory>
#include <mutex>
#include <cmath>
#include <cstdint>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// Order of the scalar parameter vector `prm` (jaxdem/pair_kernel.py, PRM_FIELDS).
enum Prm {
  kBulk = 0, kNormk, kSheark, kNdamp, kTdamp, kFric, kFricr, kRdamp, kDt, kLever,
  kGamma, kTheta, kVol, kNumPrm
};

template <typename T>
struct V3 {
  T x, y, z;
};

template <typename T>
inline V3<T> sub(V3<T> a, V3<T> b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
template <typename T>
inline V3<T> add(V3<T> a, V3<T> b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
template <typename T>
inline V3<T> mul(V3<T> a, T s) { return {a.x * s, a.y * s, a.z * s}; }
template <typename T>
inline T dot(V3<T> a, V3<T> b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
template <typename T>
inline V3<T> cross(V3<T> a, V3<T> b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <typename T, typename U>
inline V3<T> cast(V3<U> a) { return {T(a.x), T(a.y), T(a.z)}; }
template <typename T>
inline V3<T> load(const T* p) { return {p[0], p[1], p[2]}; }
template <typename T>
inline void store(T* p, V3<T> a) { p[0] = a.x; p[1] = a.y; p[2] = a.z; }

// A stored tangential vector projected onto the plane normal to n, its length kept
// (contact.tangential.rotate_to_tangent_plane).
template <typename T>
inline V3<T> rotate_to_plane(V3<T> s, V3<T> n) {
  V3<T> p = sub(s, mul(n, dot(s, n)));
  T old = dot(s, s), now = dot(p, p);
  T scale = now > T(0) ? std::sqrt(old / now) : T(0);
  return mul(p, scale);
}

// Static law choices (jaxdem/pair_kernel.py from the law table jaxdem.contact.laws): the
// rolling slot on, capillary bridges by distance on, and the rolling lever convention
// (false: Mr = fricr R_roll FN; true: a fixed lever, Mr = L FN, L = prm[kLever] [m]).
struct Flags {
  bool rolling;
  bool capillary;
  bool lever;
};

// The law slots of contact.model.evaluate for one touching contact (normal, tangential,
// rolling), from its geometry, mixed properties and history.
template <typename Q>
struct Mix {
  Q kn, kt, dn, dtc;      // stiffnesses [N/m], dashpots [N s/m], eqs. (4), (6), (8)
  Q mu_s, mu_d;           // static and sliding friction [-]
  Q kr, cr, m_cap;        // rolling stiffness [N m/rad], damper [N m s/rad], cap / FN [m]
};

template <typename Q>
struct LawOut {
  Q fn;
  V3<Q> ft, mr, xi, th;
  Q sliding;
};

template <typename Q>
inline LawOut<Q> contact_law(Q overlap, Q rate, V3<Q> n, V3<Q> vt, V3<Q> wr, V3<Q> h_t, V3<Q> h_r, Q h_s,
                             const Mix<Q>& mx, bool rolling, Q dt) {
  const Q tiny = Q(1e-30);
  LawOut<Q> o;
  // Normal: eqs. (3), (7), (8), clipped so a contact never pulls.
  o.fn = std::max(mx.kn * overlap + mx.dn * rate, Q(0));
  // Tangential: eqs. (6), (8), (9) (contact.tangential.tangential_force). The Coulomb test
  // compares squares; the square root is taken only when the contact slips.
  V3<Q> xi = add(rotate_to_plane(h_t, n), mul(vt, dt));
  V3<Q> ft = sub(mul(xi, -mx.kt), mul(vt, mx.dtc));
  const Q mag2 = dot(ft, ft) + tiny;
  const Q limit = (h_s > Q(0.5) ? mx.mu_d : std::max(mx.mu_s, mx.mu_d)) * o.fn;
  const bool slip = mag2 > limit * limit;
  if (slip) {
    ft = mul(ft, mx.mu_d * o.fn / std::sqrt(mag2));
    // At the limit the spring stores exactly the limit force (Luding 2008).
    const Q safe_kt = mx.kt > Q(0) ? mx.kt : Q(1);
    xi = {-(ft.x + mx.dtc * vt.x) / safe_kt, -(ft.y + mx.dtc * vt.y) / safe_kt, -(ft.z + mx.dtc * vt.z) / safe_kt};
  }
  o.ft = ft;
  o.xi = xi;
  o.sliding = slip ? Q(1) : Q(0);
  o.mr = {Q(0), Q(0), Q(0)};
  o.th = h_r;
  if (rolling) {
    // Rolling spring of Ai et al. 2011 (type C), capped at fricr R_roll FN (eq. 10).
    V3<Q> th = add(rotate_to_plane(h_r, n), mul(wr, dt));
    V3<Q> mt = sub(mul(th, -mx.kr), mul(wr, mx.cr));
    const Q mmag = std::sqrt(dot(mt, mt) + tiny);
    const Q mmax = mx.m_cap * o.fn;
    if (mmag > mmax) {
      mt = mul(mt, mmax / mmag);
      const Q safe_kr = mx.kr > Q(0) ? mx.kr : Q(1);
      th = {-mt.x / safe_kr, -mt.y / safe_kr, -mt.z / safe_kr};
    }
    o.th = mx.kr > Q(0) ? th : V3<Q>{Q(0), Q(0), Q(0)};
    o.mr = mt;
  }
  return o;
}

// Touching (or bridged) slots are processed in blocks: their inputs are gathered into local
// arrays, the laws run over the block as one branch-free loop that the compiler vectorises (a
// single contact is a long chain of dependent square roots and divisions; across contacts the
// work is independent), and the results are scattered back.
constexpr int kBlock = 64;

template <typename P, typename Q>
struct Block {
  int32_t slot[kBlock], i[kBlock], j[kBlock];
  P dx[kBlock], dy[kBlock], dz[kBlock], r1[kBlock], r2[kBlock];
  P dvx[kBlock], dvy[kBlock], dvz[kBlock];
  P w1x[kBlock], w1y[kBlock], w1z[kBlock], w2x[kBlock], w2y[kBlock], w2z[kBlock];
  Q m1[kBlock], m2[kBlock];
  Q htx[kBlock], hty[kBlock], htz[kBlock], hrx[kBlock], hry[kBlock], hrz[kBlock], hs[kBlock];
  // results
  P overlap[kBlock];
  Q fx[kBlock], fy[kBlock], fz[kBlock];
  Q t1x[kBlock], t1y[kBlock], t1z[kBlock], t2x[kBlock], t2y[kBlock], t2z[kBlock];
  Q xix[kBlock], xiy[kBlock], xiz[kBlock], thx[kBlock], thy[kBlock], thz[kBlock], sl[kBlock];
};

template <typename Q>
struct PairConsts {
  Q knorm, sheark, sqrt_sheark, ndamp, tdamp, fric, fricr, rdamp, dt, lever;
  bool use_lever, rolling, capillary;
  Q cap_pref, cap_vol, cap_reach;
};

// The laws of one block (contact.model.evaluate with contact.mixing.mix_particle_particle and
// contact.geometry.sphere_sphere), written without branches so that it vectorises.
template <bool kRolling, bool kCapillary, typename P, typename Q>
inline __attribute__((always_inline)) void block_laws(Block<P, Q>& b, int n, const PairConsts<Q>& c) {
  const Q tiny = Q(1e-30);
  const Q pi_q = Q(3.14159265358979323846);
  for (int k = 0; k < n; ++k) {
    // Geometry in P.
    const P dx = b.dx[k], dy = b.dy[k], dz = b.dz[k];
    const P r1p = b.r1[k], r2p = b.r2[k];
    const P dist2 = dx * dx + dy * dy + dz * dz;
    const bool safe = dist2 > P(0);
    const P dist = std::sqrt(safe ? dist2 : P(1));
    const P inv = safe ? P(1) / dist : P(0);
    const P nxp = safe ? dx * inv : P(0), nyp = safe ? dy * inv : P(0), nzp = safe ? dz * inv : P(1);
    const P overlap_p = r1p + r2p - (safe ? dist : P(0));
    b.overlap[k] = overlap_p;
    const bool touch = overlap_p > P(0);
    // Lever arms to the contact point in the middle of the overlap (they sum to the centre
    // distance: angular momentum is conserved); relative velocity there: dv - (a1 w1 + a2 w2) x n.
    const P a1p = r1p - P(0.5) * overlap_p, a2p = r2p - P(0.5) * overlap_p;
    const P ax = a1p * b.w1x[k] + a2p * b.w2x[k], ay = a1p * b.w1y[k] + a2p * b.w2y[k],
            az = a1p * b.w1z[k] + a2p * b.w2z[k];
    const P relx = b.dvx[k] - (ay * nzp - az * nyp), rely = b.dvy[k] - (az * nxp - ax * nzp),
            relz = b.dvz[k] - (ax * nyp - ay * nxp);
    const P reln = relx * nxp + rely * nyp + relz * nzp;
    const P dwx = b.w1x[k] - b.w2x[k], dwy = b.w1y[k] - b.w2y[k], dwz = b.w1z[k] - b.w2z[k];
    const P dwn = dwx * nxp + dwy * nyp + dwz * nzp;
    const P rate_p = -(b.dvx[k] * nxp + b.dvy[k] * nyp + b.dvz[k] * nzp);
    const Q nx = Q(nxp), ny = Q(nyp), nz = Q(nzp);
    const Q vtx = Q(relx - reln * nxp), vty = Q(rely - reln * nyp), vtz = Q(relz - reln * nzp);
    const Q wrx = Q(dwx - dwn * nxp), wry = Q(dwy - dwn * nyp), wrz = Q(dwz - dwn * nzp);
    const Q overlap = Q(overlap_p), rate = Q(rate_p);
    const Q r1 = Q(r1p), r2 = Q(r2p), m1 = b.m1[k], m2 = b.m2[k];
    // Mixing, eq. (4): k r1 k r2 / (k r1 + k r2) = k R_roll.
    const Q rr = r1 * r2 / (r1 + r2);
    const Q kn = c.knorm * rr;
    const Q kt = c.sheark * kn;
    const Q meff = m1 * m2 / (m1 + m2);
    const Q root = std::sqrt(meff * kn);
    const Q dn = Q(2) * c.ndamp * root;
    const Q dtc = Q(2) * c.tdamp * root * c.sqrt_sheark;
    // Normal: eqs. (3), (7), (8), clipped so a contact never pulls.
    const Q fn_raw = kn * overlap + dn * rate;
    const Q fn = touch ? (fn_raw > Q(0) ? fn_raw : Q(0)) : Q(0);
    // Tangential: the stored spring turned into the tangent plane, length kept; eqs. (6), (8), (9).
    Q hx = b.htx[k], hy = b.hty[k], hz = b.htz[k];
    Q hn = hx * nx + hy * ny + hz * nz;
    Q px = hx - hn * nx, py = hy - hn * ny, pz = hz - hn * nz;
    Q old2 = hx * hx + hy * hy + hz * hz, new2 = px * px + py * py + pz * pz;
    Q sc = new2 > Q(0) ? std::sqrt(old2 / (new2 > Q(0) ? new2 : Q(1))) : Q(0);
    Q xix = px * sc + vtx * c.dt, xiy = py * sc + vty * c.dt, xiz = pz * sc + vtz * c.dt;
    Q ftx = -kt * xix - dtc * vtx, fty = -kt * xiy - dtc * vty, ftz = -kt * xiz - dtc * vtz;
    const Q mag = std::sqrt(ftx * ftx + fty * fty + ftz * ftz + tiny);
    const Q limit = c.fric * fn;
    const bool slip = mag > limit;
    const Q fsc = slip ? c.fric * fn / mag : Q(1);
    ftx *= fsc; fty *= fsc; ftz *= fsc;
    const Q safe_kt = kt > Q(0) ? kt : Q(1);
    // At the limit the spring stores exactly the limit force (Luding 2008).
    xix = slip ? -(ftx + dtc * vtx) / safe_kt : xix;
    xiy = slip ? -(fty + dtc * vty) / safe_kt : xiy;
    xiz = slip ? -(ftz + dtc * vtz) / safe_kt : xiz;
    // Torque of the tangential force: -(a1 n) x ft on body 1, -(a2 n) x ft on body 2.
    const Q cx = ny * ftz - nz * fty, cy = nz * ftx - nx * ftz, cz = nx * fty - ny * ftx;
    const Q a1 = Q(a1p), a2 = Q(a2p);
    Q t1x = -a1 * cx, t1y = -a1 * cy, t1z = -a1 * cz;
    Q t2x = -a2 * cx, t2y = -a2 * cy, t2z = -a2 * cz;
    Q thx = Q(0), thy = Q(0), thz = Q(0);
    if (kRolling) {
      // Rolling spring of Ai et al. 2011 (type C), capped at fricr R_roll FN (eq. 10).
      const Q fr = c.use_lever ? c.lever / rr : c.fricr;
      const Q kr = Q(2.25) * kn * fr * fr * rr * rr;
      // Ai et al. 2011 eq. (19): I = I_i I_j / (I_i + I_j), I = 7/5 m r^2 about the contact.
      const Q i1 = Q(1.4) * m1 * r1 * r1, i2 = Q(1.4) * m2 * r2 * r2;
      const Q cr = Q(2) * c.rdamp * std::sqrt(i1 * i2 / (i1 + i2) * kr);
      hx = b.hrx[k]; hy = b.hry[k]; hz = b.hrz[k];
      hn = hx * nx + hy * ny + hz * nz;
      px = hx - hn * nx; py = hy - hn * ny; pz = hz - hn * nz;
      old2 = hx * hx + hy * hy + hz * hz; new2 = px * px + py * py + pz * pz;
      sc = new2 > Q(0) ? std::sqrt(old2 / (new2 > Q(0) ? new2 : Q(1))) : Q(0);
      thx = px * sc + wrx * c.dt; thy = py * sc + wry * c.dt; thz = pz * sc + wrz * c.dt;
      Q mx = -kr * thx - cr * wrx, my = -kr * thy - cr * wry, mz = -kr * thz - cr * wrz;
      const Q mmag = std::sqrt(mx * mx + my * my + mz * mz + tiny);
      const Q mmax = fr * rr * fn;
      const bool full = mmag > mmax;
      const Q msc = full ? mmax / mmag : Q(1);
      mx *= msc; my *= msc; mz *= msc;
      const Q safe_kr = kr > Q(0) ? kr : Q(1);
      thx = full ? -mx / safe_kr : thx;
      thy = full ? -my / safe_kr : thy;
      thz = full ? -mz / safe_kr : thz;
      const bool keep = touch & (kr > Q(0));
      thx = keep ? thx : Q(0); thy = keep ? thy : Q(0); thz = keep ? thz : Q(0);
      t1x += mx; t1y += my; t1z += mz;
      t2x -= mx; t2y -= my; t2z -= mz;
    }
    Q fx = fn * nx + ftx, fy = fn * ny + fty, fz = fn * nz + ftz;
    // Slots out of contact get no contact force and a cleared history.
    fx = touch ? fx : Q(0); fy = touch ? fy : Q(0); fz = touch ? fz : Q(0);
    t1x = touch ? t1x : Q(0); t1y = touch ? t1y : Q(0); t1z = touch ? t1z : Q(0);
    t2x = touch ? t2x : Q(0); t2y = touch ? t2y : Q(0); t2z = touch ? t2z : Q(0);
    if (kCapillary) {
      // Eq. (11) with eq. (13)'s volume and Lian et al.'s rupture distance
      // (contact.capillary.capillary_force): acts from contact to d_crit.
      const Q R = Q(2) * r1 * r2 / (r1 + r2);
      const Q V = c.cap_vol * (r1 * r1 * r1 + r2 * r2 * r2);
      const Q gap = -overlap;
      const Q ds = gap > Q(0) ? gap : Q(0);
      const Q f = c.cap_pref * R * (Q(1) - ds / std::sqrt(ds * ds + Q(2) * V / (pi_q * R)));
      const Q fc = gap <= c.cap_reach * std::cbrt(V) ? f : Q(0);
      fx -= fc * nx; fy -= fc * ny; fz -= fc * nz;
    }
    b.fx[k] = fx; b.fy[k] = fy; b.fz[k] = fz;
    b.t1x[k] = t1x; b.t1y[k] = t1y; b.t1z[k] = t1z;
    b.t2x[k] = t2x; b.t2y[k] = t2y; b.t2z[k] = t2z;
    b.xix[k] = touch ? xix : Q(0); b.xiy[k] = touch ? xiy : Q(0); b.xiz[k] = touch ? xiz : Q(0);
    b.thx[k] = thx; b.thy[k] = thy; b.thz[k] = thz;
    b.sl[k] = (touch & slip) ? Q(1) : Q(0);
  }
}

// One clone per instruction set: the loader picks AVX2/FMA where the CPU has it.
#define JAXDEM_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#if !defined(__x86_64__)
#undef JAXDEM_CLONES
#define JAXDEM_CLONES
#endif
template <typename P, typename Q>
inline __attribute__((always_inline)) void laws_any(Block<P, Q>& b, int n, const PairConsts<Q>& c) {
  if (c.rolling && c.capillary) block_laws<true, true>(b, n, c);
  else if (c.rolling) block_laws<true, false>(b, n, c);
  else if (c.capillary) block_laws<false, true>(b, n, c);
  else block_laws<false, false>(b, n, c);
}
JAXDEM_CLONES void laws_ff(Block<float, float>& b, int n, const PairConsts<float>& c) { laws_any(b, n, c); }
JAXDEM_CLONES void laws_df(Block<double, float>& b, int n, const PairConsts<float>& c) { laws_any(b, n, c); }
JAXDEM_CLONES void laws_dd(Block<double, double>& b, int n, const PairConsts<double>& c) { laws_any(b, n, c); }
inline void laws(Block<float, float>& b, int n, const PairConsts<float>& c) { laws_ff(b, n, c); }
inline void laws(Block<double, float>& b, int n, const PairConsts<float>& c) { laws_df(b, n, c); }
inline void laws(Block<double, double>& b, int n, const PairConsts<double>& c) { laws_dd(b, n, c); }

// A force and torque on particle j owned by another chunk, added after the chunks are done.
template <typename P>
struct Deferred {
  int32_t j;
  P f[6];
};

// Particle rows of the pair pass: x (3), r, v (3), m, w (3), padding: one or two cache lines
// per grain instead of one per field.
constexpr int kRow = 12;

template <typename P, typename Q>
void pack_rows(int64_t N, const P* x, const P* v, const P* w, const P* r, const P* m, P* pk) {
  for (int64_t i = 0; i < N; ++i) {
    P* o = pk + kRow * i;
    o[0] = x[3 * i]; o[1] = x[3 * i + 1]; o[2] = x[3 * i + 2]; o[3] = r[i];
    o[4] = v[3 * i]; o[5] = v[3 * i + 1]; o[6] = v[3 * i + 2]; o[7] = m[i];
    o[8] = w[3 * i]; o[9] = w[3 * i + 1]; o[10] = w[3 * i + 2]; o[11] = P(0);
  }
}

template <typename P, typename Q>
void pair_range(int64_t lo, int64_t hi, int64_t N, const P* pk, const int32_t* pi, const int32_t* pj, const Q* ht, const Q* hr, const Q* hs,
                const P* prm, Flags fl, P* acc, int64_t own_lo, int64_t own_hi, std::vector<Deferred<P>>* deferred,
                Q* ot, Q* orr, Q* os, P* max_ratio, int64_t* n_contacts) {
  // In place (the outputs alias the history), a cleared slot that is already zero is not rewritten.
  const bool in_place = ot == ht && orr == hr && os == hs;
  // Largest gap at which a law acts: d_crit of the two largest grains with bridges (eq. (13) and
  // Lian et al.), padded against rounding; zero without.
  P gap_reach = P(0);
  if (fl.capillary) {
    P rmax = P(0);
    for (int64_t k = 0; k < N; ++k) rmax = std::max(rmax, pk[kRow * k + 3]);
    const P theta_p = prm[kTheta];
    const P vol_max = P(4.0 / 3.0) * P(3.14159265358979323846) * prm[kVol] / P(10) * P(2) * rmax * rmax * rmax;
    gap_reach = P(1.001) * (P(1) + P(0.5) * theta_p) * std::cbrt(vol_max) + P(1e-3) * rmax;
  }
  PairConsts<Q> c;
  c.knorm = Q(prm[kBulk]) * Q(prm[kNormk]);
  c.sheark = Q(prm[kSheark]);
  c.sqrt_sheark = std::sqrt(c.sheark);
  c.ndamp = Q(prm[kNdamp]); c.tdamp = Q(prm[kTdamp]);
  c.fric = Q(prm[kFric]); c.fricr = Q(prm[kFricr]); c.rdamp = Q(prm[kRdamp]);
  c.dt = Q(prm[kDt]);
  c.use_lever = fl.lever;
  c.lever = c.use_lever ? Q(prm[kLever]) : Q(0);
  c.rolling = fl.rolling;
  c.capillary = fl.capillary;
  const Q pi_q = Q(3.14159265358979323846);
  const Q theta = Q(prm[kTheta]);
  c.cap_pref = Q(2) * pi_q * Q(prm[kGamma]) * std::cos(theta);
  c.cap_vol = Q(4.0 / 3.0) * pi_q * Q(prm[kVol]) / Q(10);
  c.cap_reach = Q(1) + Q(0.5) * theta;
  Block<P, Q> b;
  P ratio = P(0);
  int64_t count = 0;
  auto flush = [&](int n) {
    for (int k = 0; k < n; ++k) {
      const int32_t s = b.slot[k], i = b.i[k], j = b.j[k];
      const P* a = pk + kRow * i;
      const P* e = pk + kRow * j;
      b.dx[k] = a[0] - e[0]; b.dy[k] = a[1] - e[1]; b.dz[k] = a[2] - e[2];
      b.r1[k] = a[3]; b.r2[k] = e[3];
      b.dvx[k] = a[4] - e[4]; b.dvy[k] = a[5] - e[5]; b.dvz[k] = a[6] - e[6];
      b.m1[k] = Q(a[7]); b.m2[k] = Q(e[7]);
      b.w1x[k] = a[8]; b.w1y[k] = a[9]; b.w1z[k] = a[10];
      b.w2x[k] = e[8]; b.w2y[k] = e[9]; b.w2z[k] = e[10];
      b.htx[k] = ht[3 * s]; b.hty[k] = ht[3 * s + 1]; b.htz[k] = ht[3 * s + 2];
      b.hrx[k] = hr[3 * s]; b.hry[k] = hr[3 * s + 1]; b.hrz[k] = hr[3 * s + 2];
      b.hs[k] = hs[s];
    }
    laws(b, n, c);
    for (int k = 0; k < n; ++k) {
      const int32_t s = b.slot[k], i = b.i[k], j = b.j[k];
      ot[3 * s] = b.xix[k]; ot[3 * s + 1] = b.xiy[k]; ot[3 * s + 2] = b.xiz[k];
      orr[3 * s] = b.thx[k]; orr[3 * s + 1] = b.thy[k]; orr[3 * s + 2] = b.thz[k];
      os[s] = b.sl[k];
      P* ai = acc + 6 * i;
      P* aj = acc + 6 * j;
      if (i >= own_lo && i < own_hi) {  // always, for a list sorted by i
        ai[0] += P(b.fx[k]); ai[1] += P(b.fy[k]); ai[2] += P(b.fz[k]);
        ai[3] += P(b.t1x[k]); ai[4] += P(b.t1y[k]); ai[5] += P(b.t1z[k]);
      } else {
        deferred->push_back({i, {P(b.fx[k]), P(b.fy[k]), P(b.fz[k]), P(b.t1x[k]), P(b.t1y[k]), P(b.t1z[k])}});
      }
      if (j >= own_lo && j < own_hi) {
        aj[0] -= P(b.fx[k]); aj[1] -= P(b.fy[k]); aj[2] -= P(b.fz[k]);
        aj[3] += P(b.t2x[k]); aj[4] += P(b.t2y[k]); aj[5] += P(b.t2z[k]);
      } else {
        deferred->push_back({j, {-P(b.fx[k]), -P(b.fy[k]), -P(b.fz[k]), P(b.t2x[k]), P(b.t2y[k]), P(b.t2z[k])}});
      }
      if (b.overlap[k] > P(0)) {
        ratio = std::max(ratio, b.overlap[k] / std::min(b.r1[k], b.r2[k]));
        ++count;
      }
    }
  };
  int n = 0;
  for (int64_t s = lo; s < hi; ++s) {
    const int32_t i = pi[s], j = pj[s];
    bool take = i < N && j < N;
    if (take) {
      // Only slots in contact, or within the largest rupture distance with bridges on, have
      // work; the rest get a cleared history here.
      const P* a = pk + kRow * i;
      const P* e = pk + kRow * j;
      const V3<P> d = {a[0] - e[0], a[1] - e[1], a[2] - e[2]};
      const P reach = a[3] + e[3] + gap_reach;
      take = dot(d, d) < reach * reach;
    }
    if (!take) {
      if (!in_place || ot[3 * s] != Q(0) || ot[3 * s + 1] != Q(0) || ot[3 * s + 2] != Q(0) || orr[3 * s] != Q(0) ||
          orr[3 * s + 1] != Q(0) || orr[3 * s + 2] != Q(0) || os[s] != Q(0)) {
        ot[3 * s] = ot[3 * s + 1] = ot[3 * s + 2] = Q(0);
        orr[3 * s] = orr[3 * s + 1] = orr[3 * s + 2] = Q(0);
        os[s] = Q(0);
      }
      continue;
    }
    b.slot[n] = int32_t(s); b.i[n] = i; b.j[n] = j;
    if (++n == kBlock) {
      flush(n);
      n = 0;
    }
  }
  if (n) flush(n);
  *max_ratio = ratio;
  *n_contacts = count;
}

// Scratch buffers kept between calls: a fresh multi-megabyte allocation every step is paid in
// page faults. A call takes buffers from the pool and gives them back when done.
template <typename P>
class ScratchPool {
 public:
  static ScratchPool& get() {
    static ScratchPool pool;
    return pool;
  }
  std::vector<P> take(size_t n) {
    std::vector<P> v;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!free_.empty()) {
        v = std::move(free_.back());
        free_.pop_back();
      }
    }
    v.resize(n);
    return v;
  }
  void give(std::vector<P>&& v) {
    std::lock_guard<std::mutex> lock(mu_);
    if (free_.size() < 16) free_.push_back(std::move(v));
  }

 private:
  std::mutex mu_;
  std::vector<std::vector<P>> free_;
};

template <typename P, typename Q>
ffi::Error run(ffi::AnyBuffer x, ffi::AnyBuffer v, ffi::AnyBuffer w, ffi::AnyBuffer r, ffi::AnyBuffer m,
               ffi::AnyBuffer pi, ffi::AnyBuffer pj, ffi::AnyBuffer ht, ffi::AnyBuffer hr, ffi::AnyBuffer hs,
               ffi::AnyBuffer prm, ffi::Result<ffi::AnyBuffer> acc, ffi::Result<ffi::AnyBuffer> ot,
               ffi::Result<ffi::AnyBuffer> orr, ffi::Result<ffi::AnyBuffer> os,
               ffi::Result<ffi::AnyBuffer> stats, Flags fl, int64_t threads,
               ffi::ThreadPool pool) {
  const int64_t N = r.element_count();
  const int64_t C = pi.element_count();
  if (prm.element_count() != kNumPrm) return ffi::Error::InvalidArgument("jaxdem_pair_forces: bad parameter vector");
  const P* xp = x.typed_data<P>();
  const P* vp = v.typed_data<P>();
  const P* wp = w.typed_data<P>();
  const P* rp = r.typed_data<P>();
  const P* mp = m.typed_data<P>();
  const int32_t* ip = pi.typed_data<int32_t>();
  const int32_t* jp = pj.typed_data<int32_t>();
  const Q* htp = ht.typed_data<Q>();
  const Q* hrp = hr.typed_data<Q>();
  const Q* hsp = hs.typed_data<Q>();
  const P* pp = prm.typed_data<P>();
  P* accp = acc->typed_data<P>();
  Q* otp = ot->typed_data<Q>();
  Q* orp = orr->typed_data<Q>();
  Q* osp = os->typed_data<Q>();
  P* st = stats->typed_data<P>();
  const int64_t T0 = std::max<int64_t>(1, std::min<int64_t>(threads, C / 4096 + 1));
  // Chunks of slots split where the first index i changes; chunk t owns the particles from its
  // first i to the next chunk's first i and writes their sums directly (a chunk's i all lie in
  // its range, and so do most j for grains in a spatial order); a force on a particle another
  // chunk owns is deferred and added after all chunks, in chunk order, so the result does not
  // depend on scheduling. Chunks are claimed from a counter by the caller and by tasks on XLA's
  // own thread pool (no second set of threads competes with XLA's for the cores); the caller
  // runs every chunk no task has claimed, so the call completes even when the pool has no free
  // thread. The state is shared with the tasks, which may start after the call has returned.
  std::vector<int64_t> cut{0};
  for (int64_t t = 1; t < T0; ++t) {
    int64_t b0 = std::max(cut.back(), C * t / T0);
    while (b0 < C && b0 > 0 && ip[b0] == ip[b0 - 1]) ++b0;
    if (b0 > cut.back() && b0 < C) cut.push_back(b0);
  }
  cut.push_back(C);
  const int64_t T = int64_t(cut.size()) - 1;
  std::vector<int64_t> own(T + 1);
  own[0] = 0;
  for (int64_t t = 1; t < T; ++t) own[t] = std::min<int64_t>(ip[cut[t]], N);
  own[T] = N;
  struct Shared {
    std::atomic<int64_t> next{0}, done{0};
    std::vector<std::vector<Deferred<P>>> deferred;
    std::vector<P> ratios;
    std::vector<int64_t> counts;
    std::vector<P> rows;
    ~Shared() { ScratchPool<P>::get().give(std::move(rows)); }
  };
  auto sh = std::make_shared<Shared>();
  sh->rows = ScratchPool<P>::get().take(kRow * N);
  pack_rows<P, Q>(N, xp, vp, wp, rp, mp, sh->rows.data());
  const P* rows = sh->rows.data();
  sh->deferred.resize(T);
  sh->ratios.assign(T, P(0));
  sh->counts.assign(T, 0);
  auto claim = [=](Shared* st) {
    for (int64_t t; (t = st->next.fetch_add(1)) < T;) {
      std::fill(accp + 6 * own[t], accp + 6 * own[t + 1], P(0));
      pair_range<P, Q>(cut[t], cut[t + 1], N, rows, ip, jp, htp, hrp, hsp, pp, fl, accp, own[t], own[t + 1],
                       &st->deferred[t], otp, orp, osp, &st->ratios[t], &st->counts[t]);
      st->done.fetch_add(1, std::memory_order_release);
    }
  };
  for (int64_t t = 1; t < T; ++t) pool.Schedule([sh, claim]() { claim(sh.get()); });
  claim(sh.get());
  while (sh->done.load(std::memory_order_acquire) < T) std::this_thread::yield();
  for (int64_t t = 0; t < T; ++t) {
    for (const auto& d : sh->deferred[t]) {
      P* a = accp + 6 * d.j;
      for (int k = 0; k < 6; ++k) a[k] += d.f[k];
    }
  }
  P ratio = P(0);
  int64_t count = 0;
  for (int64_t t = 0; t < T; ++t) {
    ratio = std::max(ratio, sh->ratios[t]);
    count += sh->counts[t];
  }
  st[0] = ratio;
  st[1] = P(count);
  return ffi::Error::Success();
}

ffi::Error pair_forces(ffi::AnyBuffer x, ffi::AnyBuffer v, ffi::AnyBuffer w, ffi::AnyBuffer r, ffi::AnyBuffer m,
                       ffi::AnyBuffer pi, ffi::AnyBuffer pj, ffi::AnyBuffer ht, ffi::AnyBuffer hr,
                       ffi::AnyBuffer hs, ffi::AnyBuffer prm, ffi::Result<ffi::AnyBuffer> acc,
                       ffi::Result<ffi::AnyBuffer> ot, ffi::Result<ffi::AnyBuffer> orr,
                       ffi::Result<ffi::AnyBuffer> os, ffi::Result<ffi::AnyBuffer> stats, int64_t rolling,
                       int64_t capillary, int64_t lever, int64_t threads, ffi::ThreadPool pool) {
  const Flags fl{rolling != 0, capillary != 0, lever != 0};
  const auto pt = x.element_type();
  const auto qt = ht.element_type();
  if (pi.element_type() != ffi::DataType::S32 || pj.element_type() != ffi::DataType::S32)
    return ffi::Error::InvalidArgument("jaxdem_pair_forces: pair indices must be int32");
  if (pt == ffi::DataType::F32 && qt == ffi::DataType::F32)
    return run<float, float>(x, v, w, r, m, pi, pj, ht, hr, hs, prm, acc, ot, orr, os, stats, fl, threads, pool);
  if (pt == ffi::DataType::F64 && qt == ffi::DataType::F64)
    return run<double, double>(x, v, w, r, m, pi, pj, ht, hr, hs, prm, acc, ot, orr, os, stats, fl, threads, pool);
  if (pt == ffi::DataType::F64 && qt == ffi::DataType::F32)
    return run<double, float>(x, v, w, r, m, pi, pj, ht, hr, hs, prm, acc, ot, orr, os, stats, fl, threads, pool);
  return ffi::Error::InvalidArgument("jaxdem_pair_forces: unsupported dtype combination");
}


// Order of the wall parameter vector (jaxdem/pair_kernel.py, WALL_PRM_FIELDS).
enum WallPrm {
  wBulk = 0, wNormk, wSheark, wNdamp, wTdamp, wFrics, wFricd, wFricr, wRdamp, wDt, wLever, kNumWallPrm
};

// Particle-wall pass for planes and finite cylinders (walls.wall_geometry_entries,
// contact.geometry.sphere_point, contact.mixing.mix_particle_wall): entries (p, w) sorted by
// particle, the wall index global (planes first, then cylinders).
template <typename P, typename Q>
ffi::Error run_walls(ffi::AnyBuffer x, ffi::AnyBuffer v, ffi::AnyBuffer w, ffi::AnyBuffer r, ffi::AnyBuffer m,
                     ffi::AnyBuffer active, ffi::AnyBuffer wp, ffi::AnyBuffer ww, ffi::AnyBuffer ht,
                     ffi::AnyBuffer hr, ffi::AnyBuffer hs, ffi::AnyBuffer plane_point, ffi::AnyBuffer plane_normal,
                     ffi::AnyBuffer plane_velocity, ffi::AnyBuffer cyl_base, ffi::AnyBuffer cyl_axis,
                     ffi::AnyBuffer cyl_radius, ffi::AnyBuffer cyl_length, ffi::AnyBuffer cyl_side,
                     ffi::AnyBuffer cyl_velocity, ffi::AnyBuffer prm, ffi::AnyBuffer acc_in,
                     ffi::Result<ffi::AnyBuffer> acc, ffi::Result<ffi::AnyBuffer> ot, ffi::Result<ffi::AnyBuffer> orr, ffi::Result<ffi::AnyBuffer> os,
                     ffi::Result<ffi::AnyBuffer> entry_force, ffi::Result<ffi::AnyBuffer> wall_force,
                     ffi::Result<ffi::AnyBuffer> stats, bool rolling, bool use_lever) {
  const int64_t N = r.element_count();
  const int64_t E = wp.element_count();
  const int64_t NP = plane_point.element_count() / 3, NC = cyl_radius.element_count();
  if (prm.element_count() != kNumWallPrm) return ffi::Error::InvalidArgument("jaxdem_wall_forces: bad parameter vector");
  const P* xp = x.typed_data<P>();
  const P* vp = v.typed_data<P>();
  const P* wv = w.typed_data<P>();
  const P* rp = r.typed_data<P>();
  const P* mp = m.typed_data<P>();
  const bool* act = active.typed_data<bool>();
  const int32_t* pp = wp.typed_data<int32_t>();
  const int32_t* wi = ww.typed_data<int32_t>();
  const Q* htp = ht.typed_data<Q>();
  const Q* hrp = hr.typed_data<Q>();
  const Q* hsp = hs.typed_data<Q>();
  const P* ppt = plane_point.typed_data<P>();
  const P* pnr = plane_normal.typed_data<P>();
  const P* pvl = plane_velocity.typed_data<P>();
  const P* cbs = cyl_base.typed_data<P>();
  const P* cax = cyl_axis.typed_data<P>();
  const P* crd = cyl_radius.typed_data<P>();
  const P* cln = cyl_length.typed_data<P>();
  const P* csd = cyl_side.typed_data<P>();
  const P* cvl = cyl_velocity.typed_data<P>();
  const P* q = prm.typed_data<P>();
  P* accp = acc->typed_data<P>();
  Q* otp = ot->typed_data<Q>();
  Q* orp = orr->typed_data<Q>();
  Q* osp = os->typed_data<Q>();
  P* efp = entry_force->typed_data<P>();
  P* wfp = wall_force->typed_data<P>();
  P* st = stats->typed_data<P>();
  // The wall forces are added to the pair pass's sums (acc_in, normally the same buffer).
  const P* acc0 = acc_in.typed_data<P>();
  if (acc0 != accp) std::copy(acc0, acc0 + 6 * N, accp);
  std::fill(wfp, wfp + 3 * (NP + NC), P(0));
  const Q k = Q(q[wBulk]), normk = Q(q[wNormk]), sheark = Q(q[wSheark]);
  const Q ndamp = Q(q[wNdamp]), tdamp = Q(q[wTdamp]), rdamp = Q(q[wRdamp]);
  const Q frics = Q(q[wFrics]), fricd = Q(q[wFricd]), fricr = Q(q[wFricr]);
  const Q lever = use_lever ? Q(q[wLever]) : Q(0);
  const Q dt = Q(q[wDt]);
  const Q sqrt_sheark = std::sqrt(sheark);
  P ratio = P(0);
  for (int64_t e = 0; e < E; ++e) {
    const int32_t p = pp[e], wl = wi[e];
    Q* t_out = otp + 3 * e;
    Q* r_out = orp + 3 * e;
    P* f_out = efp + 3 * e;
    bool valid = p < N && wl >= 0 && wl < NP + NC;
    V3<P> point{}, normal{}, vel{};
    P dist = P(0);
    const P rad = valid ? rp[p] : P(1);
    if (valid) {
      const V3<P> xc = load(xp + 3 * p);
      if (wl < NP) {
        // walls.plane_closest
        normal = load(pnr + 3 * wl);
        dist = dot(sub(xc, load(ppt + 3 * wl)), normal);
        point = sub(xc, mul(normal, dist));
        vel = load(pvl + 3 * wl);
      } else {
        // walls.cylinder_closest: signed radial distance within the axial extent, rim beyond.
        const int64_t c = wl - NP;
        const V3<P> axis = load(cax + 3 * c), base = load(cbs + 3 * c);
        const P R = crd[c], L = cln[c], side = csd[c];
        const V3<P> rel = sub(xc, base);
        const P h = dot(rel, axis);
        const V3<P> radial = sub(rel, mul(axis, h));
        const P rho2 = dot(radial, radial);
        V3<P> e_r;
        P rho;
        if (rho2 > P(0)) {
          rho = std::sqrt(rho2);
          e_r = {radial.x / rho, radial.y / rho, radial.z / rho};
        } else {
          const V3<P> trial = std::fabs(axis.x) < P(0.9) ? V3<P>{P(1), P(0), P(0)} : V3<P>{P(0), P(1), P(0)};
          const V3<P> pr = sub(trial, mul(axis, dot(trial, axis)));
          const P ln = std::sqrt(dot(pr, pr));
          e_r = {pr.x / ln, pr.y / ln, pr.z / ln};
          rho = P(0);
        }
        const P hc = std::min(std::max(h, P(0)), L);
        point = add(add(base, mul(axis, hc)), mul(e_r, R));
        const V3<P> d = sub(xc, point);
        const P dd2 = dot(d, d);
        const bool okd = dd2 > P(0);
        const P dd = okd ? std::sqrt(dd2) : P(1);
        const bool in_range = h >= P(0) && h <= L;
        if (in_range || !okd) normal = mul(e_r, -side);
        else normal = {d.x / dd, d.y / dd, d.z / dd};
        dist = in_range ? side * (R - rho) : dd;
        vel = load(cvl + 3 * c);
      }
      valid = act[p] && dist > -rad;
    }
    const P overlap_p = rad - dist;
    if (!valid || !(overlap_p > P(0))) {
      t_out[0] = t_out[1] = t_out[2] = Q(0);
      r_out[0] = r_out[1] = r_out[2] = Q(0);
      osp[e] = Q(0);
      f_out[0] = f_out[1] = f_out[2] = P(0);
      continue;
    }
    // contact.geometry.sphere_point
    const V3<P> wc = load(wv + 3 * p);
    const V3<P> dv = sub(load(vp + 3 * p), vel);
    const V3<P> rel = sub(dv, cross(mul(wc, rad), normal));
    const V3<Q> n = cast<Q>(normal);
    const V3<Q> vt = cast<Q>(sub(rel, mul(normal, dot(rel, normal))));
    const V3<Q> wr = cast<Q>(sub(wc, mul(normal, dot(wc, normal))));
    const Q rate = Q(-dot(dv, normal));
    // contact.mixing.mix_particle_wall: the wall is rigid and infinitely large and massive.
    const Q r1 = Q(rad), m1 = Q(mp[p]);
    Mix<Q> mx;
    mx.kn = k * r1 * normk;
    mx.kt = sheark * mx.kn;
    const Q root = std::sqrt(m1 * mx.kn);
    mx.dn = Q(2) * ndamp * root;
    mx.dtc = Q(2) * tdamp * root * sqrt_sheark;
    mx.mu_s = frics;
    mx.mu_d = fricd;
    const Q fr = use_lever ? lever / r1 : fricr;
    mx.kr = Q(2.25) * mx.kn * fr * fr * r1 * r1;
    mx.cr = Q(2) * rdamp * std::sqrt(Q(1.4) * m1 * r1 * r1 * mx.kr);
    mx.m_cap = fr * r1;
    const LawOut<Q> o = contact_law(Q(overlap_p), rate, n, vt, wr, load(htp + 3 * e), load(hrp + 3 * e), hsp[e],
                                    mx, rolling, dt);
    const V3<Q> force = add(mul(n, o.fn), o.ft);
    const V3<Q> t1 = add(mul(cross(mul(n, r1), o.ft), Q(-1)), o.mr);
    store(t_out, o.xi);
    store(r_out, rolling ? o.th : V3<Q>{Q(0), Q(0), Q(0)});
    osp[e] = o.sliding;
    f_out[0] = P(force.x); f_out[1] = P(force.y); f_out[2] = P(force.z);
    P* a = accp + 6 * p;
    a[0] += P(force.x); a[1] += P(force.y); a[2] += P(force.z);
    a[3] += P(t1.x); a[4] += P(t1.y); a[5] += P(t1.z);
    P* wf = wfp + 3 * wl;
    wf[0] -= P(force.x); wf[1] -= P(force.y); wf[2] -= P(force.z);
    ratio = std::max(ratio, overlap_p / rad);
  }
  st[0] = ratio;
  return ffi::Error::Success();
}

ffi::Error wall_forces(ffi::AnyBuffer x, ffi::AnyBuffer v, ffi::AnyBuffer w, ffi::AnyBuffer r, ffi::AnyBuffer m,
                       ffi::AnyBuffer active, ffi::AnyBuffer wp, ffi::AnyBuffer ww, ffi::AnyBuffer ht,
                       ffi::AnyBuffer hr, ffi::AnyBuffer hs, ffi::AnyBuffer plane_point, ffi::AnyBuffer plane_normal,
                       ffi::AnyBuffer plane_velocity, ffi::AnyBuffer cyl_base, ffi::AnyBuffer cyl_axis,
                       ffi::AnyBuffer cyl_radius, ffi::AnyBuffer cyl_length, ffi::AnyBuffer cyl_side,
                       ffi::AnyBuffer cyl_velocity, ffi::AnyBuffer prm, ffi::AnyBuffer acc_in,
                       ffi::Result<ffi::AnyBuffer> acc, ffi::Result<ffi::AnyBuffer> ot, ffi::Result<ffi::AnyBuffer> orr, ffi::Result<ffi::AnyBuffer> os,
                       ffi::Result<ffi::AnyBuffer> entry_force, ffi::Result<ffi::AnyBuffer> wall_force,
                       ffi::Result<ffi::AnyBuffer> stats, int64_t rolling, int64_t lever) {
  const auto pt = x.element_type();
  const auto qt = ht.element_type();
  if (active.element_type() != ffi::DataType::PRED || wp.element_type() != ffi::DataType::S32 ||
      ww.element_type() != ffi::DataType::S32)
    return ffi::Error::InvalidArgument("jaxdem_wall_forces: active must be bool and the entries int32");
#define JAXDEM_WALLS(PT, QT)                                                                                   \
  run_walls<PT, QT>(x, v, w, r, m, active, wp, ww, ht, hr, hs, plane_point, plane_normal, plane_velocity,      \
                    cyl_base, cyl_axis, cyl_radius, cyl_length, cyl_side, cyl_velocity, prm, acc_in, acc, ot, orr, os, \
                    entry_force, wall_force, stats, rolling != 0, lever != 0)
  if (pt == ffi::DataType::F32 && qt == ffi::DataType::F32) return JAXDEM_WALLS(float, float);
  if (pt == ffi::DataType::F64 && qt == ffi::DataType::F64) return JAXDEM_WALLS(double, double);
  if (pt == ffi::DataType::F64 && qt == ffi::DataType::F32) return JAXDEM_WALLS(double, float);
#undef JAXDEM_WALLS
  return ffi::Error::InvalidArgument("jaxdem_wall_forces: unsupported dtype combination");
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxdemPairForces, pair_forces,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // x [m] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // v [m/s] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // w [rad/s] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // r [m] (N,)
                                  .Arg<ffi::AnyBuffer>()  // m [kg] (N,)
                                  .Arg<ffi::AnyBuffer>()  // i (C,) int32
                                  .Arg<ffi::AnyBuffer>()  // j (C,) int32
                                  .Arg<ffi::AnyBuffer>()  // tangential history [m] (C, 3)
                                  .Arg<ffi::AnyBuffer>()  // rolling history [rad] (C, 3)
                                  .Arg<ffi::AnyBuffer>()  // sliding flag (C,)
                                  .Arg<ffi::AnyBuffer>()  // scalar parameters (kNumPrm,)
                                  .Ret<ffi::AnyBuffer>()  // force and torque per particle (N, 6)
                                  .Ret<ffi::AnyBuffer>()  // new tangential history
                                  .Ret<ffi::AnyBuffer>()  // new rolling history
                                  .Ret<ffi::AnyBuffer>()  // new sliding flag
                                  .Ret<ffi::AnyBuffer>()  // (largest overlap / smaller radius, contacts)
                                  .Attr<int64_t>("rolling")
                                  .Attr<int64_t>("capillary")
                                  .Attr<int64_t>("lever")
                                  .Attr<int64_t>("threads")
                                  .Ctx<ffi::ThreadPool>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxdemWallForces, wall_forces,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()  // x [m] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // v [m/s] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // w [rad/s] (N, 3)
                                  .Arg<ffi::AnyBuffer>()  // r [m] (N,)
                                  .Arg<ffi::AnyBuffer>()  // m [kg] (N,)
                                  .Arg<ffi::AnyBuffer>()  // active (N,) bool
                                  .Arg<ffi::AnyBuffer>()  // entry particle (E,) int32
                                  .Arg<ffi::AnyBuffer>()  // entry wall (E,) int32
                                  .Arg<ffi::AnyBuffer>()  // tangential history [m] (E, 3)
                                  .Arg<ffi::AnyBuffer>()  // rolling history [rad] (E, 3)
                                  .Arg<ffi::AnyBuffer>()  // sliding flag (E,)
                                  .Arg<ffi::AnyBuffer>()  // plane point [m] (P, 3)
                                  .Arg<ffi::AnyBuffer>()  // plane normal (P, 3)
                                  .Arg<ffi::AnyBuffer>()  // plane velocity [m/s] (P, 3)
                                  .Arg<ffi::AnyBuffer>()  // cylinder base [m] (C, 3)
                                  .Arg<ffi::AnyBuffer>()  // cylinder axis (C, 3)
                                  .Arg<ffi::AnyBuffer>()  // cylinder radius [m] (C,)
                                  .Arg<ffi::AnyBuffer>()  // cylinder length [m] (C,)
                                  .Arg<ffi::AnyBuffer>()  // cylinder side (C,)
                                  .Arg<ffi::AnyBuffer>()  // cylinder velocity [m/s] (C, 3)
                                  .Arg<ffi::AnyBuffer>()  // scalar parameters (kNumWallPrm,)
                                  .Arg<ffi::AnyBuffer>()  // force and torque per particle so far (N, 6)
                                  .Ret<ffi::AnyBuffer>()  // the same plus the walls' (N, 6)
                                  .Ret<ffi::AnyBuffer>()  // new tangential history
                                  .Ret<ffi::AnyBuffer>()  // new rolling history
                                  .Ret<ffi::AnyBuffer>()  // new sliding flag
                                  .Ret<ffi::AnyBuffer>()  // force of each entry on its particle (E, 3)
                                  .Ret<ffi::AnyBuffer>()  // force of the particles on each wall (W, 3)
                                  .Ret<ffi::AnyBuffer>()  // (largest overlap / radius,)
                                  .Attr<int64_t>("rolling")
                                  .Attr<int64_t>("lever"));
