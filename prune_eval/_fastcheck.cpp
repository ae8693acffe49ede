// Collision checking of the Panda against a tree, eight configurations at a time, and the
// RRT-Connect loop that calls it: the compiled core of prune_eval.collision and prune_eval.plan.rrtc.
//
// Same tests, in the same order, as the hierarchy the Python module documents (link bounding
// spheres, clusters, spheres; a distance grid, then round-cone distances), but every step runs
// across eight SIMD lanes, one configuration each, as VAMP does. A motion's states are checked
// eight at a time in bisection order, so a collision in the middle is found in the first batch.
// Bound with pybind11 (the end of this file): a Kernel is built from named arrays, checked for
// shape where they enter, and keeps them alive; its methods release the GIL while they run.
//
// setup.py builds this file once per SIMD level (x86-64-v4 = AVX-512, v3 = AVX2 + FMA, the
// x86-64 baseline) as the modules _fastcheck_<level>, and prune_eval.collision imports the best
// one the CPU runs (cpu_level, asked of the baseline build), so one wheel runs on every node.

#include <cmath>
#include <cstdint>
#include <algorithm>
#include <chrono>
#include <memory>
#include <initializer_list>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#ifdef __AVX512F__
#include <immintrin.h>
#endif

namespace {

constexpr int NL = 8;
constexpr int MAX_FRAMES = 16;
constexpr int MAX_CLUSTERS = 96;
constexpr int MAX_SPHERES = 384;
constexpr int MAX_DOF = 8;
// A world of at most this many capsules, all of them balls, is checked without the grid
// (near_a_ball): per state of a free motion it is as fast at 16 balls and slower at 32, and
// slower at every size where the capsules are round cones (docs/decisions.md).
constexpr int64_t FEW_BALLS = 16;

typedef double vd __attribute__((vector_size(8 * NL)));
typedef int64_t vm __attribute__((vector_size(8 * NL)));
typedef int64_t vi __attribute__((vector_size(8 * NL)));
typedef int32_t vi32 __attribute__((vector_size(4 * NL)));

}  // namespace

namespace {

// The arrays and numbers the checks read; filled by Kernel from arrays it keeps alive.
struct Ctx {
    int64_t dof, n_steps, n_frames, n_pairs;
    int64_t first_vs_ground, first_vs_stand;  // the first frames tested against them (collision.py's)
    const double *q_lo, *q_hi, *base34, *step_origin;
    const int64_t *step_joint;
    const double *sph_c, *sph_r;
    const int64_t *frame_start;
    const double *bs_c, *bs_r;
    const int64_t *self_pairs;
    const double *cl_c, *cl_r;
    const int64_t *cl_start, *frame_cl_start;
    int64_t n_caps;
    const double *caps, *tree_box, *grid_lo;
    double inv_cell;
    const uint8_t *cell_dist_q;
    const int32_t *cell_start, *cell_items;
    double cell_m, dist_quantum, ground_z;
    const double *stand;
    double dims_m1[3];  // the grid's cells per axis, less one
    // a world of at most FEW_BALLS balls (capsules whose ends coincide), as near_a_ball tests
    // it: (x, y, z, radius) each; none in any other world
    int64_t n_balls;
    const double *balls;
    // self-pair tables (collision.py's self_pair_tables): per pair, its table or -1; per table,
    // its two joints, their lower limits and cells per radian, its cells per joint, where its
    // cells start in table_free, and per cell whether the pair is clear throughout
    const int64_t *pair_table, *table_joint, *table_dims, *table_start;
    const double *table_lo, *table_inv_step;
    const uint8_t *table_free;
};

// The SIMD level this build was compiled for, and the highest the running CPU has:
// 4 = x86-64-v4 (AVX-512), 3 = x86-64-v3 (AVX2, FMA), 1 = the baseline (or not x86-64).
int64_t simd_level() {
#if defined(__AVX512F__) && defined(__AVX512DQ__) && defined(__AVX512VL__) && defined(__AVX512BW__)
    return 4;
#elif defined(__AVX2__) && defined(__FMA__)
    return 3;
#else
    return 1;
#endif
}
int64_t cpu_level() {
#if defined(__x86_64__)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("x86-64-v4")) return 4;
    if (__builtin_cpu_supports("x86-64-v3")) return 3;
#endif
    return 1;
}

}  // namespace

namespace {

inline vd splat(double x) { return vd{} + x; }
inline bool any(vm m) {
#ifdef __AVX512F__
    return _mm512_test_epi64_mask((__m512i)m, (__m512i)m) != 0;
#else
    int64_t r = 0;
    for (int l = 0; l < NL; l++) r |= m[l];
    return r != 0;
#endif
}
inline vd vmax(vd a, vd b) { return a > b ? a : b; }
// Truncation toward zero of values within +-2^31, through 32-bit integers: double <-> int64 lane
// conversions exist only in AVX-512, and an AVX2 or baseline build would do them lane by lane.
inline vi trunc_int(vd x) { return __builtin_convertvector(__builtin_convertvector(x, vi32), vi); }
inline vd trunc_double(vd x) { return __builtin_convertvector(__builtin_convertvector(x, vi32), vd); }
inline vd vsqrt(vd x) {
    vd r;
    for (int l = 0; l < NL; l++) r[l] = std::sqrt(x[l]);
    return r;
}

// fdlibm's kernels on |r| <= pi/4 after a two-part reduction by pi/2: joint angles stay within
// +-4 rad, so the reduction is exact to far below the 1e-12 the checks need.
inline void vsincos(vd x, vd *s_out, vd *c_out) {
    const double PIO2_1 = 1.57079632673412561417e+00, PIO2_1T = 6.07710050650619224932e-11;
    // the nearest integer to x 2 / pi: adding and taking away 1.5 2^52 rounds in every lane
    const double ROUND = 0x1.8p52;
    vd kf = (x * 0.63661977236758134308 + ROUND) - ROUND;
    vd r = (x - kf * PIO2_1) - kf * PIO2_1T;
    vd z = r * r;
    vd s = r + z * r * (-1.66666666666666324348e-01 + z * (8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04
            + z * (2.75573137070700676789e-06 + z * (-2.50507602534068634195e-08 + z * 1.58969099521155010221e-10)))));
    vd c = 1.0 - 0.5 * z + z * z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03
            + z * (2.48015872894767294178e-05 + z * (-2.75573143513906633035e-07 + z * (2.08757232129817482790e-09
            + z * -1.13596475577881948265e-11)))));
    vi n = trunc_int(kf);
    vm swap = (n & 1) != 0;
    vd sv = swap ? c : s, cv = swap ? s : c;
    *s_out = (n & 2) != 0 ? -sv : sv;
    *c_out = ((n + 1) & 2) != 0 ? -cv : cv;
}

struct Frame {
    vd m[3][4];
};

struct Scratch {
    Frame fr[MAX_FRAMES];
    vd bs[MAX_FRAMES][3];
    vd cl[MAX_CLUSTERS][3];
    vd sp[MAX_SPHERES][3];
    bool frame_cl_placed[MAX_FRAMES];
    bool cl_sp_placed[MAX_CLUSTERS];
};

inline void to_world(const Frame &F, const double *p, vd out[3]) {
    for (int i = 0; i < 3; i++) out[i] = F.m[i][0] * p[0] + F.m[i][1] * p[1] + F.m[i][2] * p[2] + F.m[i][3];
}

void forward_kinematics(const Ctx *c, const vd *q, Frame *fr) {
    vd cs[MAX_DOF], sn[MAX_DOF];
    for (int j = 0; j < c->dof; j++) vsincos(q[j], &sn[j], &cs[j]);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) fr[0].m[i][j] = splat(c->base34[i * 4 + j]);
    for (int k = 0; k < c->n_steps; k++) {
        const double *O = c->step_origin + 12 * k;
        const Frame &A = fr[k];
        Frame &B = fr[k + 1];
        for (int i = 0; i < 3; i++) {
            vd a0 = A.m[i][0], a1 = A.m[i][1], a2 = A.m[i][2];
            for (int j = 0; j < 4; j++) B.m[i][j] = a0 * O[j] + a1 * O[4 + j] + a2 * O[8 + j];
            B.m[i][3] += A.m[i][3];
        }
        int64_t jn = c->step_joint[k];
        if (jn >= 0) {
            vd co = cs[jn], si = sn[jn];
            for (int i = 0; i < 3; i++) {
                vd x = B.m[i][0], y = B.m[i][1];
                B.m[i][0] = co * x + si * y;
                B.m[i][1] = co * y - si * x;
            }
        }
    }
}

inline vd box_distance2(const vd p[3], const double *b) {
    vd d2 = splat(0.0);
    for (int a = 0; a < 3; a++) {
        vd d = vmax(vmax(b[a] - p[a], p[a] - b[3 + a]), splat(0.0));
        d2 += d * d;
    }
    return d2;
}

// Lanes of `need` where a ball of a world of balls lies within r of p, exactly: every ball tested
// across the lanes at once by squared distances, as VAMP tests its spheres. Cheaper than the
// grid's bound, its lookup and the lane-by-lane test of a cell's capsules (for a few balls only).
inline vm near_a_ball(const Ctx *c, const vd p[3], double r, vm need) {
    vm hit = vm{};
    for (int64_t k = 0; k < c->n_balls; k++) {
        const double *b = c->balls + 4 * k;
        const vd dx = p[0] - b[0], dy = p[1] - b[1], dz = p[2] - b[2];
        hit |= dx * dx + dy * dy + dz * dz < (r + b[3]) * (r + b[3]);
    }
    return hit & need;
}

// Lanes of `need` where the point p may lie within r of a capsule: within r of the capsules' box,
// and the distance from p's grid cell centre to the capsules, less the distance from p to that
// centre, below r (a lower bound: distances are 1-Lipschitz; cells are clamped to the grid, so
// the bound holds anywhere). Writes each lane's cell into `cell`. In a world of balls tested
// directly (Ctx::n_balls) the answer is exact (near_a_ball) and `cell` is left unset.
inline vm may_touch_tree(const Ctx *c, const vd p[3], double r, vm need, vi *cell) {
    need &= box_distance2(p, c->tree_box) < r * r;
    if (!any(need)) return need;
    if (c->n_balls > 0) return near_a_ball(c, p, r, need);
    vd dc2 = splat(0.0), flat = splat(0.0);
    for (int a = 0; a < 3; a++) {
        // clamped first (a NaN goes to 0), so the truncation stays within 32 bits
        vd x = (p[a] - c->grid_lo[a]) * c->inv_cell;
        x = x > 0.0 ? x : 0.0;
        vd i = trunc_double(x < c->dims_m1[a] ? x : c->dims_m1[a]);
        vd d = p[a] - (c->grid_lo[a] + (i + 0.5) * c->cell_m);
        dc2 += d * d;
        flat = a == 0 ? i : flat * (c->dims_m1[a] + 1.0) + i;
    }
    vi idx = trunc_int(flat);  // below 2^31: collision.py refuses larger grids
    vd g;
    for (int l = 0; l < NL; l++) g[l] = c->cell_dist_q[idx[l]];
    *cell = idx;
    return need & (g * c->dist_quantum - vsqrt(dc2) < r);
}

inline double capsule_distance(double px, double py, double pz, const double *k) {
    double ax = k[0], ay = k[1], az = k[2];
    double ex = k[3] - ax, ey = k[4] - ay, ez = k[5] - az;
    double r0 = k[6], r1 = k[7];
    double wx = px - ax, wy = py - ay, wz = pz - az;
    double L2 = ex * ex + ey * ey + ez * ez;
    double dr = r1 - r0;
    if (L2 < 1e-18 || L2 <= dr * dr) {
        double d0 = std::sqrt(wx * wx + wy * wy + wz * wz) - r0;
        double vx = px - k[3], vy = py - k[4], vz = pz - k[5];
        double d1 = std::sqrt(vx * vx + vy * vy + vz * vz) - r1;
        return d0 < d1 ? d0 : d1;
    }
    double t0 = (wx * ex + wy * ey + wz * ez) / L2;
    double hx = wx - t0 * ex, hy = wy - t0 * ey, hz = wz - t0 * ez;
    double h = std::sqrt(hx * hx + hy * hy + hz * hz);
    double L = std::sqrt(L2);
    double t = t0 + dr * h / (L * std::sqrt(L2 - dr * dr));
    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    double s = t - t0;
    return std::sqrt(L2 * s * s + h * h) - (r0 + dr * t);
}

// Lanes of `need` where a sphere of radius r at p touches a capsule.
inline vm sphere_hits_tree(const Ctx *c, const vd p[3], double r, vm need) {
    vi cell;
    need = may_touch_tree(c, p, r, need, &cell);
    if (c->n_balls > 0) return need;  // exact there
    vm hit = vm{};
    if (!any(need)) return hit;
    for (int l = 0; l < NL; l++) {
        if (!need[l]) continue;
        const double x = p[0][l], y = p[1][l], z = p[2][l];
        for (int32_t j = c->cell_start[cell[l]]; j < c->cell_start[cell[l] + 1]; j++)
            if (capsule_distance(x, y, z, c->caps + 8 * (int64_t)c->cell_items[j]) < r) {
                hit[l] = -1;
                break;
            }
    }
    return hit;
}

inline vm overlap(const vd a[3], const vd b[3], double r) {
    vd dx = a[0] - b[0], dy = a[1] - b[1], dz = a[2] - b[2];
    return dx * dx + dy * dy + dz * dz < r * r;
}

void place_spheres(const Frame &F, const double *centres, int64_t s0, int64_t s1, vd (*out)[3]) {
    for (int64_t s = s0; s < s1; s++) to_world(F, centres + 3 * s, out[s]);
}

// Lanes of `need` whose two joint angles fall in a cell of table t where its pair is clear.
inline vm table_clears(const Ctx *c, int64_t t, const vd *q, vm need) {
    vd flat = splat(0.0);
    for (int k = 0; k < 2; k++) {
        const int64_t j = c->table_joint[2 * t + k];
        const double top = (double)(c->table_dims[2 * t + k] - 1);
        vd x = (q[j] - c->table_lo[2 * t + k]) * c->table_inv_step[2 * t + k];
        x = x > 0.0 ? x : 0.0;  // within the joint limits already; the clamps keep the index in the table
        vd i = trunc_double(x < top ? x : top);
        flat = k == 0 ? i : flat * (top + 1.0) + i;
    }
    const vi idx = trunc_int(flat);
    const uint8_t *free = c->table_free + c->table_start[t];
    vm out = vm{};
    for (int l = 0; l < NL; l++) out[l] = need[l] && free[idx[l]] ? -1 : 0;
    return out;
}

// The lanes (of `live`) where configuration q collides or leaves the joint limits. With
// `stop_at_any`, returns as soon as one lane is found invalid (a motion check needs no more).
vm check(const Ctx *c, const vd *q, vm live, bool stop_at_any, Scratch &S) {
    vm bad = vm{};
    // written so that NaN is outside
    for (int j = 0; j < c->dof; j++) bad |= ~((q[j] >= c->q_lo[j]) & (q[j] <= c->q_hi[j]));
    bad &= live;
    if (stop_at_any && any(bad)) return bad;
    forward_kinematics(c, q, S.fr);
    const int64_t nf = c->n_frames;
    const bool has_stand = c->stand[5] > c->stand[2];
    const bool has_tree = c->n_caps > 0;
    for (int64_t f = 0; f < nf; f++) S.frame_cl_placed[f] = false;
    for (int64_t k = c->frame_cl_start[0]; k < c->frame_cl_start[nf]; k++) S.cl_sp_placed[k] = false;
    const vm none = vm{};
    for (int64_t f = 0; f < nf; f++) {
        if (c->frame_start[f + 1] == c->frame_start[f]) continue;
        vm open = live & ~bad;
        if (!any(open)) return bad;
        vd *b = S.bs[f];
        to_world(S.fr[f], c->bs_c + 3 * f, b);
        const double br = c->bs_r[f];
        vm near_ground = f >= c->first_vs_ground ? (b[2] - br < c->ground_z) & open : none;
        vm near_stand = f >= c->first_vs_stand && has_stand ? (box_distance2(b, c->stand) < br * br) & open : none;
        vi cell;
        vm near_tree = has_tree ? may_touch_tree(c, b, br, open, &cell) : none;
        if (!any(near_ground | near_stand | near_tree)) continue;
        for (int64_t k = c->frame_cl_start[f]; k < c->frame_cl_start[f + 1]; k++) {
            vd ctr[3];
            to_world(S.fr[f], c->cl_c + 3 * k, ctr);
            const double cr = c->cl_r[k];
            vm g = any(near_ground) ? near_ground & (ctr[2] - cr < c->ground_z) : none;
            vm st = any(near_stand) ? near_stand & (box_distance2(ctr, c->stand) < cr * cr) : none;
            vm tr = any(near_tree) ? may_touch_tree(c, ctr, cr, near_tree, &cell) : none;
            if (!any(g | st | tr)) continue;
            place_spheres(S.fr[f], c->sph_c, c->cl_start[k], c->cl_start[k + 1], S.sp);
            S.cl_sp_placed[k] = true;
            for (int64_t s = c->cl_start[k]; s < c->cl_start[k + 1]; s++) {
                const vd *p = S.sp[s];
                const double r = c->sph_r[s];
                if (any(g)) bad |= g & (p[2] - r < c->ground_z);
                if (any(st)) bad |= st & (box_distance2(p, c->stand) < r * r);
                if (any(tr)) bad |= sphere_hits_tree(c, p, r, tr & ~bad);
            }
            if (stop_at_any && any(bad)) return bad;
        }
    }
    for (int64_t p = 0; p < c->n_pairs; p++) {
        const int64_t a = c->self_pairs[2 * p], b = c->self_pairs[2 * p + 1];
        vm open = live & ~bad;
        vm near = overlap(S.bs[a], S.bs[b], c->bs_r[a] + c->bs_r[b]) & open;
        if (!any(near)) continue;
        if (c->pair_table[p] >= 0) {
            near &= ~table_clears(c, c->pair_table[p], q, near);
            if (!any(near)) continue;
        }
        for (int64_t fa : {a, b})
            if (!S.frame_cl_placed[fa]) {
                place_spheres(S.fr[fa], c->cl_c, c->frame_cl_start[fa], c->frame_cl_start[fa + 1], S.cl);
                S.frame_cl_placed[fa] = true;
            }
        for (int64_t ka = c->frame_cl_start[a]; ka < c->frame_cl_start[a + 1]; ka++) {
            vm near_a = near & overlap(S.cl[ka], S.bs[b], c->cl_r[ka] + c->bs_r[b]);
            if (!any(near_a)) continue;
            for (int64_t kb = c->frame_cl_start[b]; kb < c->frame_cl_start[b + 1]; kb++) {
                vm near_ab = near_a & overlap(S.cl[ka], S.cl[kb], c->cl_r[ka] + c->cl_r[kb]);
                if (!any(near_ab)) continue;
                if (!S.cl_sp_placed[ka]) {
                    place_spheres(S.fr[a], c->sph_c, c->cl_start[ka], c->cl_start[ka + 1], S.sp);
                    S.cl_sp_placed[ka] = true;
                }
                if (!S.cl_sp_placed[kb]) {
                    place_spheres(S.fr[b], c->sph_c, c->cl_start[kb], c->cl_start[kb + 1], S.sp);
                    S.cl_sp_placed[kb] = true;
                }
                for (int64_t i = c->cl_start[ka]; i < c->cl_start[ka + 1]; i++)
                    for (int64_t j = c->cl_start[kb]; j < c->cl_start[kb + 1]; j++)
                        bad |= near_ab & overlap(S.sp[i], S.sp[j], c->sph_r[i] + c->sph_r[j]);
                if (stop_at_any && any(bad)) return bad;
            }
        }
    }
    return bad;
}

inline vm lanes_below(int n) {
    vm m;
    for (int l = 0; l < NL; l++) m[l] = l < n ? -1 : 0;
    return m;
}

// Validity of n configurations (rows of qs) into out, eight at a time.
void configs_valid(const Ctx *c, const double *qs, int64_t n, uint8_t *out, Scratch &S) {
    const int64_t dof = c->dof;
    for (int64_t b0 = 0; b0 < n; b0 += NL) {
        int m = n - b0 < NL ? (int)(n - b0) : NL;
        vd q[MAX_DOF];
        for (int j = 0; j < dof; j++)
            for (int l = 0; l < NL; l++) q[j][l] = qs[(b0 + (l < m ? l : 0)) * dof + j];
        vm bad = check(c, q, lanes_below(m), false, S);
        for (int l = 0; l < m; l++) out[b0 + l] = bad[l] == 0;
    }
}

// Whether every state of the straight motion q0 -> q1 is valid (q0 assumed valid): the states
// i / n of the way for i = 1..n, n = ceil(|q1 - q0| states_per_rad), q1 first, then in bisection
// order (every state i = s * odd for the largest power of two s dividing i), coarse first.
bool motion_valid(const Ctx *c, const double *q0, const double *q1, double states_per_rad, Scratch &S) {
    const int64_t dof = c->dof;
    double d2 = 0.0;
    for (int j = 0; j < dof; j++) d2 += (q1[j] - q0[j]) * (q1[j] - q0[j]);
    if (!std::isfinite(d2)) return false;
    int64_t n = (int64_t)std::ceil(std::sqrt(d2) * states_per_rad);
    if (n < 1) n = 1;
    int64_t idx[NL];
    int cnt = 0;
    idx[cnt++] = n;
    const vm all = lanes_below(NL);
    auto flush = [&]() {
        vd q[MAX_DOF];
        for (int l = 0; l < NL; l++) {
            int64_t i = idx[l < cnt ? l : 0];
            double t = (double)i / (double)n;
            for (int j = 0; j < dof; j++) q[j][l] = i == n ? q1[j] : q0[j] + t * (q1[j] - q0[j]);
        }
        cnt = 0;
        return !any(check(c, q, all, true, S));
    };
    int64_t stride = 1;
    while (stride * 2 <= n) stride *= 2;
    for (; stride >= 1; stride /= 2)
        for (int64_t i = stride; i < n; i += 2 * stride) {
            idx[cnt++] = i;
            if (cnt == NL && !flush()) return false;
        }
    return cnt == 0 || flush();
}

// xoshiro256+ (Blackman and Vigna), seeded by splitmix64: the planner's own generator, so that
// a seed gives the same tree wherever it runs.
inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
inline double next_uniform(uint64_t *s) {
    uint64_t result = s[0] + s[3];
    uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return (double)(result >> 11) * 0x1.0p-53;
}

// The node of nodes (n, dof) nearest to q; its squared distance into *d2_out when given.
int64_t nearest(const double *nodes, int64_t n, const double *q, int64_t dof, double *d2_out = nullptr) {
    int64_t best = 0;
    double best_d = 1e300;
    for (int64_t i = 0; i < n; i++) {
        double d = 0.0;
        for (int64_t j = 0; j < dof; j++) {
            double t = nodes[i * dof + j] - q[j];
            d += t * t;
        }
        if (d < best_d) best = i, best_d = d;
    }
    if (d2_out) *d2_out = best_d;
    return best;
}

bool steer(const double *from, const double *to, double range, double *out, int64_t dof) {
    double d = 0.0;
    for (int64_t j = 0; j < dof; j++) d += (to[j] - from[j]) * (to[j] - from[j]);
    d = std::sqrt(d);
    if (d <= range) {
        for (int64_t j = 0; j < dof; j++) out[j] = to[j];
        return true;
    }
    double s = range / d;
    for (int64_t j = 0; j < dof; j++) out[j] = from[j] + s * (to[j] - from[j]);
    return false;
}

}  // namespace

namespace {

// Whether the spheres s0:s1 (the pruner's frame) touch neither the ground nor the tree with
// that frame at each of n poses (rows of (n, 3, 4) T_world_frame), eight poses at a time.
void tools_free(const Ctx *c, const double *T_world_frame, int64_t n, int64_t s0, int64_t s1, uint8_t *out) {
    for (int64_t b0 = 0; b0 < n; b0 += NL) {
        const int m = n - b0 < NL ? (int)(n - b0) : NL;
        Frame F;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 4; j++)
                for (int l = 0; l < NL; l++) F.m[i][j][l] = T_world_frame[(b0 + (l < m ? l : 0)) * 12 + 4 * i + j];
        vm bad = vm{};
        const vm live = lanes_below(m);
        for (int64_t s = s0; s < s1; s++) {
            vd p[3];
            to_world(F, c->sph_c + 3 * s, p);
            const double r = c->sph_r[s];
            bad |= (p[2] - r < c->ground_z) & live;
            if (c->n_caps > 0) bad |= sphere_hits_tree(c, p, r, live & ~bad);
        }
        for (int l = 0; l < m; l++) out[b0 + l] = bad[l] == 0;
    }
}

void motions_valid(const Ctx *c, const double *q0s, const double *q1s, int64_t n, double states_per_rad,
                      uint8_t *out) {
    Scratch S;
    for (int64_t k = 0; k < n; k++) out[k] = motion_valid(c, q0s + k * c->dof, q1s + k * c->dof, states_per_rad, S);
}

// The ends of a query in one call: each goal's validity into goal_ok; returns -3 (invalid start),
// -2 (no valid goal), the first valid goal the straight motion reaches (with try_direct), or -1.
int64_t check_ends(const Ctx *c, const double *start, const double *goals, int64_t n_goals,
                      double states_per_rad, int64_t try_direct, uint8_t *goal_ok) {
    Scratch S;
    uint8_t start_ok;
    configs_valid(c, start, 1, &start_ok, S);
    if (!start_ok) return -3;
    configs_valid(c, goals, n_goals, goal_ok, S);
    bool any_ok = false;
    for (int64_t g = 0; g < n_goals; g++) any_ok = any_ok || goal_ok[g];
    if (!any_ok) return -2;
    if (try_direct)
        for (int64_t g = 0; g < n_goals; g++)
            if (goal_ok[g] && motion_valid(c, start, goals + g * c->dof, states_per_rad, S)) return g;
    return -1;
}

void seed_rng(uint64_t seed, uint64_t *rng) {
    for (int k = 0; k < 4; k++) {
        uint64_t z = (seed += 0x9e3779b97f4a7c15ULL);
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
        rng[k] = z ^ (z >> 31);
    }
}

// RRT-Connect's settings, prune_eval.plan.rrtc.RRTCConfig's fields of the same names.
struct SearchSettings {
    double range_rad = 1.0;
    double states_per_rad = 32.0;
    bool dynamic_domain = false;
    double domain_radius_rad = 4.0;
    double domain_alpha = 1e-4;
    double domain_min_radius_rad = 1.0;
    bool balance = false;
    double tree_ratio = 1.0;
    bool connect_from_new = false;
};

// One tree's storage: nodes (cap, dof), parents (cap), dynamic-domain radii (cap, +inf until the
// node's first failed extension).
struct Tree {
    double *nodes;
    int64_t *parent;
    double *radius;
};

// Up to `iterations` RRT-Connect iterations on the start tree and the goal tree, as
// prune_eval.plan.rrtc documents: counts = [n_s, n_g, iterations so far]; state = [which tree
// extends next (0: start), the path's node in the start tree, in the goal tree (-1: none, the
// other half ends at a root)]. Returns 0 (running), 1 (solved) or 2 (a tree's storage of `cap`
// nodes is full).
//
// Dynamic domain (Yershova et al. 2005): a sample farther from its nearest node than that node's
// radius is dropped (the iteration still counts); a node's first failed extension sets its radius
// to domain_radius_rad, later failures shrink it by (1 - alpha) down to domain_min_radius_rad, and
// successes grow a finite radius by (1 + alpha). Balancing: the trees take turns, save that the
// tree that extended last extends again while the other has at least (1 + tree_ratio) times its
// nodes.
int64_t rrtc_chunk(const Ctx *c, Tree ts, Tree tg, int64_t cap, int64_t *counts, int64_t *state, int64_t iterations,
                   const SearchSettings &p, uint64_t *rng) {
    Scratch S;
    const int64_t dof = c->dof;
    const double inf = std::numeric_limits<double>::infinity();
    double q_rand[MAX_DOF], q_new[MAX_DOF];
    // the most nodes one iteration adds to a tree: the extension and a connect across the whole
    // joint box; an iteration starts only with that much room, so that a full store never cuts
    // one short and a seed plans the same path whatever the storage it started with
    double diagonal2 = 0.0;
    for (int64_t j = 0; j < dof; j++) diagonal2 += (c->q_hi[j] - c->q_lo[j]) * (c->q_hi[j] - c->q_lo[j]);
    const int64_t room = 2 + (int64_t)std::ceil(std::sqrt(diagonal2) / p.range_rad);
    for (int64_t it = 0; it < iterations; it++) {
        if (counts[0] + room >= cap || counts[1] + room >= cap) return 2;
        counts[2] += 1;
        for (int64_t j = 0; j < dof; j++) q_rand[j] = c->q_lo[j] + next_uniform(rng) * (c->q_hi[j] - c->q_lo[j]);
        int next = (int)state[0];
        if (p.balance && (double)counts[next] >= (1.0 + p.tree_ratio) * (double)counts[1 - next]) next = 1 - next;
        const bool from_start = next == 0;
        state[0] = 1 - next;
        const int na = from_start ? 0 : 1, nb = 1 - na;
        const Tree &a = from_start ? ts : tg, &b = from_start ? tg : ts;
        double d2;
        const int64_t i = nearest(a.nodes, counts[na], q_rand, dof, &d2);
        if (p.dynamic_domain && d2 > a.radius[i] * a.radius[i]) continue;
        steer(a.nodes + i * dof, q_rand, p.range_rad, q_new, dof);
        if (!motion_valid(c, a.nodes + i * dof, q_new, p.states_per_rad, S)) {
            if (p.dynamic_domain)
                a.radius[i] = a.radius[i] == inf ? p.domain_radius_rad
                                                 : std::max(a.radius[i] * (1.0 - p.domain_alpha), p.domain_min_radius_rad);
            continue;
        }
        if (p.dynamic_domain && a.radius[i] != inf) a.radius[i] *= 1.0 + p.domain_alpha;
        const int64_t ia = counts[na];
        for (int64_t j = 0; j < dof; j++) a.nodes[ia * dof + j] = q_new[j];
        a.parent[ia] = i;
        a.radius[ia] = inf;
        counts[na] += 1;
        if (p.connect_from_new) {
            // connect: the new node's tree goes on towards the other tree's nearest node, in equal
            // steps of at most range_rad; the last step lands on that node exactly
            double d2b;
            const int64_t jn = nearest(b.nodes, counts[nb], q_new, dof, &d2b);
            const double *q_b = b.nodes + jn * dof;
            int64_t steps = (int64_t)std::ceil(std::sqrt(d2b) / p.range_rad);
            if (steps < 1) steps = 1;
            int64_t prev = ia;
            bool blocked = false;
            for (int64_t k = 1; k <= steps && !blocked; k++) {
                if (counts[na] >= cap - 1) return 2;  // the store's bound; `room` keeps it from being met
                const int64_t jk = counts[na];
                double *q_next = a.nodes + jk * dof;
                const double t = (double)k / (double)steps;
                for (int64_t j = 0; j < dof; j++) q_next[j] = k == steps ? q_b[j] : q_new[j] + t * (q_b[j] - q_new[j]);
                blocked = !motion_valid(c, a.nodes + prev * dof, q_next, p.states_per_rad, S);
                if (blocked) break;
                a.parent[jk] = prev;
                a.radius[jk] = inf;
                counts[na] += 1;
                prev = jk;
            }
            if (!blocked) {  // a's last node is b's node jn: the path goes on from jn's parent
                state[1] = from_start ? prev : b.parent[jn];
                state[2] = from_start ? b.parent[jn] : prev;
                return 1;
            }
            continue;
        }
        // connect: grow the other tree towards the new node until it arrives or is blocked
        int64_t jn = nearest(b.nodes, counts[nb], q_new, dof);
        while (true) {
            if (counts[nb] >= cap - 1) return 2;  // the store's bound; `room` keeps it from being met
            const int64_t jb = counts[nb];
            bool reached = steer(b.nodes + jn * dof, q_new, p.range_rad, b.nodes + jb * dof, dof);
            if (!motion_valid(c, b.nodes + jn * dof, b.nodes + jb * dof, p.states_per_rad, S)) break;
            b.parent[jb] = jn;
            b.radius[jb] = inf;
            counts[nb] += 1;
            jn = jb;
            if (reached) {
                state[1] = from_start ? ia : jb;
                state[2] = from_start ? jb : ia;
                return 1;
            }
        }
    }
    return 0;
}


// A buffer of n values, left unset (a tree's storage: the loop writes every entry before it reads
// it, and filling thousands of nodes would cost as much as a short search).
template <class T>
std::unique_ptr<T[]> unset(int64_t n) {
    return std::unique_ptr<T[]>(new T[n]);
}

// One RRT-Connect query's search state: the two trees (storage doubled when full), the counts
// and turn rrtc_chunk keeps, and the seeded generator. A seed gives the same search whatever the
// starting capacity (rrtc_chunk starts an iteration only with room for all it may add).
class Search {
  public:
    Search(const Ctx *c, const double *start, const double *goals, int64_t n_goals, const SearchSettings &settings,
           uint64_t seed, int64_t capacity)
        : c_(c), settings_(settings), n_goals_(n_goals), cap_(std::max<int64_t>(capacity, 2 * n_goals + 2)) {
        for (int t = 0; t < 2; t++) {
            nodes_[t] = unset<double>(cap_ * c->dof);
            parent_[t] = unset<int64_t>(cap_);
            radius_[t] = unset<double>(cap_);
        }
        // the roots: parentless, with an unbounded domain
        const double inf = std::numeric_limits<double>::infinity();
        std::copy(start, start + c->dof, nodes_[0].get());
        parent_[0][0] = -1, radius_[0][0] = inf;
        std::copy(goals, goals + n_goals * c->dof, nodes_[1].get());
        for (int64_t g = 0; g < n_goals; g++) parent_[1][g] = -1, radius_[1][g] = inf;
        counts_[0] = 1, counts_[1] = n_goals, counts_[2] = 0;
        state_[0] = 0, state_[1] = state_[2] = -1;
        seed_rng(seed, rng_);
    }

    // Up to `iterations` more iterations, `chunk` at a time with the clock read between chunks, until
    // the trees meet or timeout_s (from `t0`) has passed: 1 (solved) or 0.
    int64_t run(int64_t iterations, double timeout_s, int64_t chunk, std::chrono::steady_clock::time_point t0) {
        const int64_t last = counts_[2] + iterations;
        while (status_ != 1) {
            const int64_t budget = std::min(chunk, last - counts_[2]);
            const std::chrono::duration<double> spent = std::chrono::steady_clock::now() - t0;
            if (budget <= 0 || spent.count() > timeout_s) break;
            const Tree ts{nodes_[0].get(), parent_[0].get(), radius_[0].get()};
            const Tree tg{nodes_[1].get(), parent_[1].get(), radius_[1].get()};
            status_ = rrtc_chunk(c_, ts, tg, cap_, counts_, state_, budget, settings_, rng_);
            if (status_ == 2) grow();
        }
        return status_ == 1 ? 1 : 0;
    }

    // The raw path, start to goal (the trees' halves joined), and the goal root it ends at.
    std::vector<double> path(int64_t *goal) const {
        const int64_t dof = c_->dof;
        std::vector<int64_t> half_s, half_g;
        for (int64_t i = state_[1]; i >= 0; i = parent_[0][i]) half_s.push_back(i);
        for (int64_t i = state_[2]; i >= 0; i = parent_[1][i]) half_g.push_back(i);
        std::vector<double> out;
        out.reserve((half_s.size() + half_g.size()) * dof);
        for (auto it = half_s.rbegin(); it != half_s.rend(); ++it)
            out.insert(out.end(), &nodes_[0][*it * dof], &nodes_[0][*it * dof] + dof);
        for (int64_t i : half_g) out.insert(out.end(), &nodes_[1][i * dof], &nodes_[1][i * dof] + dof);
        // the last node is a goal root itself (or a copy of one, where the start tree's connect
        // landed on it): the nearest root
        const double *end = out.data() + out.size() - dof;
        *goal = nearest(nodes_[1].get(), n_goals_, end, dof);
        return out;
    }

    const int64_t *counts() const { return counts_; }
    int64_t turn() const { return state_[0]; }
    const double *radius(int t) const { return radius_[t].get(); }

  private:
    void grow() {
        const int64_t dof = c_->dof;
        for (int t = 0; t < 2; t++) {
            auto nodes = unset<double>(2 * cap_ * dof);
            auto parent = unset<int64_t>(2 * cap_);
            auto radius = unset<double>(2 * cap_);
            std::copy(nodes_[t].get(), nodes_[t].get() + counts_[t] * dof, nodes.get());
            std::copy(parent_[t].get(), parent_[t].get() + counts_[t], parent.get());
            std::copy(radius_[t].get(), radius_[t].get() + counts_[t], radius.get());
            nodes_[t] = std::move(nodes), parent_[t] = std::move(parent), radius_[t] = std::move(radius);
        }
        cap_ *= 2;
    }

    const Ctx *c_;
    SearchSettings settings_;
    int64_t n_goals_;  // the goal tree's roots, its first nodes
    int64_t cap_;
    std::unique_ptr<double[]> nodes_[2], radius_[2];
    std::unique_ptr<int64_t[]> parent_[2];
    int64_t counts_[3], state_[3];
    uint64_t rng_[4];
    int64_t status_ = 0;
};

// A whole query in one call, as prune_eval.plan.rrtc.plan_rrtc documents: the ends (the straight
// motion to each valid goal first), then the search among the valid goals.
struct PlanOutcome {
    int64_t status;      // 1 solved, 0 out of time or iterations, -3 invalid start, -2 no valid goal
    int64_t goal_index;  // the goal reached, a row of the goals given (-1 unless solved)
    int64_t iterations;  // 0 where the straight motion solved it
    std::vector<double> path;  // the raw path, (nodes, dof) row-major
    int64_t dof;
    double seconds = 0.0;  // this call's own clock, from its start to its outcome (VAMP's nanoseconds' span)
};

PlanOutcome search_query(const Ctx *c, const double *start, const double *goals, int64_t n_goals,
                         const SearchSettings &settings, uint64_t seed, double timeout_s, int64_t max_iterations,
                         int64_t capacity, int64_t chunk, std::chrono::steady_clock::time_point t0) {
    const int64_t dof = c->dof;
    std::vector<uint8_t> ok(n_goals);
    const int64_t code = check_ends(c, start, goals, n_goals, settings.states_per_rad, true, ok.data());
    if (code == -3 || code == -2) return {code, -1, 0, {}, dof};
    if (code >= 0) {
        std::vector<double> path(start, start + dof);
        path.insert(path.end(), goals + code * dof, goals + (code + 1) * dof);
        return {1, code, 0, path, dof};
    }
    std::vector<int64_t> ids;
    std::vector<double> valid;
    for (int64_t g = 0; g < n_goals; g++)
        if (ok[g]) ids.push_back(g), valid.insert(valid.end(), goals + g * dof, goals + (g + 1) * dof);
    Search search(c, start, valid.data(), (int64_t)ids.size(), settings, seed, capacity);
    const int64_t status = search.run(max_iterations, timeout_s, chunk, t0);
    if (status != 1) return {0, -1, search.counts()[2], {}, dof};
    int64_t root;
    std::vector<double> path = search.path(&root);
    return {1, ids[root], search.counts()[2], std::move(path), dof};
}

PlanOutcome plan(const Ctx *c, const double *start, const double *goals, int64_t n_goals,
                 const SearchSettings &settings, uint64_t seed, double timeout_s, int64_t max_iterations,
                 int64_t capacity, int64_t chunk) {
    const auto t0 = std::chrono::steady_clock::now();
    PlanOutcome out = search_query(c, start, goals, n_goals, settings, seed, timeout_s, max_iterations, capacity,
                                   chunk, t0);
    out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return out;
}

// ---- Scalar kernels: the one implementation of each, used by the SIMD checks above (capsule
// distance) and called from Python (kinematics, IK refinement, the grid), so no second copy lives
// in numba. Plain IEEE arithmetic in a fixed order: every build gives the same answers.

// The (F, 3, 4) frames of one configuration; frame 0 is the base (base34).
void frames_into(const double *q, const double *base34, const double *step_origin, const int64_t *step_joint,
                 int64_t n_steps, double *out) {
    for (int k = 0; k < 12; k++) out[k] = base34[k];
    for (int64_t k = 0; k < n_steps; k++) {
        const double *prev = out + 12 * k, *o = step_origin + 12 * k;
        double *next = out + 12 * (k + 1);
        for (int i = 0; i < 3; i++) {
            const double a0 = prev[4 * i], a1 = prev[4 * i + 1], a2 = prev[4 * i + 2];
            for (int j = 0; j < 4; j++) {
                double v = a0 * o[j] + a1 * o[4 + j] + a2 * o[8 + j];
                if (j == 3) v += prev[4 * i + 3];
                next[4 * i + j] = v;
            }
        }
        const int64_t jn = step_joint[k];
        if (jn >= 0) {
            const double c = std::cos(q[jn]), sn = std::sin(q[jn]);
            for (int i = 0; i < 3; i++) {
                const double x = next[4 * i], y = next[4 * i + 1];
                next[4 * i] = c * x + sn * y;
                next[4 * i + 1] = -sn * x + c * y;
            }
        }
    }
}

// 6-D error of the TCP frame (the last) towards T_target (4, 4): translation, then the rotation
// R_target R^T as angle-axis; returns the angle.
double pose_error(const double *frames, int64_t n_frames, const double *T, double *err) {
    const double *tcp = frames + 12 * (n_frames - 1);
    for (int i = 0; i < 3; i++) err[i] = T[4 * i + 3] - tcp[4 * i + 3];
    auto re = [&](int i, int j) {
        return T[4 * i] * tcp[4 * j] + T[4 * i + 1] * tcp[4 * j + 1] + T[4 * i + 2] * tcp[4 * j + 2];
    };
    double c = (re(0, 0) + re(1, 1) + re(2, 2) - 1.0) / 2.0;
    c = c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c);
    const double angle = std::acos(c);
    const double vx = re(2, 1) - re(1, 2), vy = re(0, 2) - re(2, 0), vz = re(1, 0) - re(0, 1);
    const double sn = std::sin(angle);
    const double f = sn < 1e-9 ? 0.5 : angle / (2.0 * sn);
    err[3] = vx * f;
    err[4] = vy * f;
    err[5] = vz * f;
    return angle;
}

// y = A^-1 b for a symmetric positive definite 6x6 A (row-major, factored in place) by Cholesky.
void solve_spd6(double *A, const double *b, double *y) {
    for (int j = 0; j < 6; j++) {
        double s = A[6 * j + j];
        for (int k = 0; k < j; k++) s -= A[6 * j + k] * A[6 * j + k];
        const double d = std::sqrt(s > 1e-300 ? s : 1e-300);
        A[6 * j + j] = d;
        for (int i = j + 1; i < 6; i++) {
            double t = A[6 * i + j];
            for (int k = 0; k < j; k++) t -= A[6 * i + k] * A[6 * j + k];
            A[6 * i + j] = t / d;
        }
    }
    for (int i = 0; i < 6; i++) {
        double t = b[i];
        for (int k = 0; k < i; k++) t -= A[6 * i + k] * y[k];
        y[i] = t / A[6 * i + i];
    }
    for (int i = 5; i >= 0; i--) {
        double t = y[i];
        for (int k = i + 1; k < 6; k++) t -= A[6 * k + i] * y[k];
        y[i] = t / A[6 * i + i];
    }
}

// Damped least squares on each row of q (n, dof) towards its pose (n, 4, 4), in place, each step
// projected onto [q_lo, q_hi] (prune_eval.ik.solvers.refine_dls documents the arguments).
void refine_dls(double *q, const double *T_target, int64_t n, int64_t dof, int64_t steps, double damping,
                const double *q_lo, const double *q_hi, const double *step_origin, const int64_t *step_joint,
                int64_t n_steps, int64_t frozen, double done_m, double done_rad, int64_t give_up_step,
                double give_up_m, double *pos_err, double *ang_err) {
    const int64_t n_frames = n_steps + 1;
    std::vector<double> frames(12 * n_frames);
    const double base[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    double err[6], A[36], y[6];
    std::vector<double> J(6 * dof);
    const double *tcp;
    for (int64_t m = 0; m < n; m++) {
        double *qm = q + m * dof;
        for (int64_t it = 0; it <= steps; it++) {
            frames_into(qm, base, step_origin, step_joint, n_steps, frames.data());
            const double angle = pose_error(frames.data(), n_frames, T_target + 16 * m, err);
            const double pos = std::sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2]);
            if (it == steps || (pos < done_m && angle < done_rad) || (it == give_up_step && pos > give_up_m)) {
                pos_err[m] = pos;
                ang_err[m] = angle;
                break;
            }
            tcp = frames.data() + 12 * (n_frames - 1);
            int64_t col = 0;
            for (int64_t k = 0; k < n_steps; k++) {
                if (step_joint[k] < 0) continue;
                const double *f = frames.data() + 12 * (k + 1);
                const double zx = f[2], zy = f[6], zz = f[10];
                const double dx = tcp[3] - f[3], dy = tcp[7] - f[7], dz = tcp[11] - f[11];
                double *c = J.data();
                c[0 * dof + col] = zy * dz - zz * dy;
                c[1 * dof + col] = zz * dx - zx * dz;
                c[2 * dof + col] = zx * dy - zy * dx;
                c[3 * dof + col] = zx;
                c[4 * dof + col] = zy;
                c[5 * dof + col] = zz;
                if (col == frozen)
                    for (int i = 0; i < 6; i++) c[i * dof + col] = 0.0;
                col++;
            }
            for (int i = 0; i < 6; i++)
                for (int j = 0; j < 6; j++) {
                    double t = 0.0;
                    for (int64_t k = 0; k < dof; k++) t += J[i * dof + k] * J[j * dof + k];
                    A[6 * i + j] = t + (i == j ? damping * damping : 0.0);
                }
            solve_spd6(A, err, y);
            for (int64_t k = 0; k < dof; k++) {
                double t = 0.0;
                for (int i = 0; i < 6; i++) t += J[i * dof + k] * y[i];
                const double v = qm[k] + t;
                qm[k] = v < q_lo[k] ? q_lo[k] : (v > q_hi[k] ? q_hi[k] : v);
            }
        }
    }
}

// Per cell of the grid: the distance from its centre to the capsules (capped at dist_cap_m), and
// the capsules within reach_m, as CSR (counts (cells + 1,) offsets, items); see collision.py.
void build_grid(const double *caps, int64_t n_caps, const double *lo, double cell_m, const int64_t *dims,
                double reach_m, double dist_cap_m, std::vector<double> &dist, std::vector<int64_t> &counts,
                std::vector<int32_t> &items) {
    const int64_t nx = dims[0], ny = dims[1], nz = dims[2], ncell = nx * ny * nz;
    dist.assign(ncell, dist_cap_m);
    counts.assign(ncell + 1, 0);
    std::vector<int64_t> fill;
    for (int pass = 0; pass < 2; pass++) {
        if (pass == 1) {
            for (int64_t c = 0; c < ncell; c++) counts[c + 1] += counts[c];
            items.assign(counts[ncell], 0);
            fill.assign(counts.begin(), counts.end() - 1);
        }
        for (int64_t k = 0; k < n_caps; k++) {
            const double *cap = caps + 8 * k;
            const double rk = (cap[6] > cap[7] ? cap[6] : cap[7]) + (pass == 1 ? reach_m : dist_cap_m);
            int64_t i0[3], i1[3];
            for (int a = 0; a < 3; a++) {
                const double mn = (cap[a] < cap[3 + a] ? cap[a] : cap[3 + a]) - rk;
                const double mx = (cap[a] > cap[3 + a] ? cap[a] : cap[3 + a]) + rk;
                const int64_t f0 = (int64_t)std::floor((mn - lo[a]) / cell_m);
                const int64_t f1 = (int64_t)std::floor((mx - lo[a]) / cell_m);
                i0[a] = f0 > 0 ? f0 : 0;
                i1[a] = f1 < dims[a] - 1 ? f1 : dims[a] - 1;
            }
            for (int64_t ix = i0[0]; ix <= i1[0]; ix++) {
                const double cx = lo[0] + (ix + 0.5) * cell_m;
                for (int64_t iy = i0[1]; iy <= i1[1]; iy++) {
                    const double cy = lo[1] + (iy + 0.5) * cell_m;
                    for (int64_t iz = i0[2]; iz <= i1[2]; iz++) {
                        const double cz = lo[2] + (iz + 0.5) * cell_m;
                        const double d = capsule_distance(cx, cy, cz, cap);
                        const int64_t cell = (ix * ny + iy) * nz + iz;
                        if (pass == 0 && d < dist[cell]) dist[cell] = d;
                        if (d <= reach_m) {
                            if (pass == 0)
                                counts[cell + 1] += 1;
                            else
                                items[fill[cell]++] = (int32_t)k;
                        }
                    }
                }
            }
        }
    }
}

namespace py = pybind11;
template <class T>
using arr = py::array_t<T, py::array::c_style | py::array::forcecast>;

// ``a``'s data after checking its shape (-1: any size); the error names the field.
template <class T>
const T *field(const arr<T> &a, const char *name, std::initializer_list<py::ssize_t> shape) {
    bool ok = a.ndim() == (py::ssize_t)shape.size();
    int k = 0;
    for (py::ssize_t n : shape) {
        ok = ok && (n < 0 || a.shape(k) == n);
        k++;
    }
    if (!ok) {
        std::string want, got;
        for (py::ssize_t n : shape) want += (want.empty() ? "" : ", ") + (n < 0 ? std::string("N") : std::to_string(n));
        for (py::ssize_t i = 0; i < a.ndim(); i++) got += (got.empty() ? "" : ", ") + std::to_string(a.shape(i));
        throw std::invalid_argument(std::string(name) + " must have shape (" + want + "), got (" + got + ")");
    }
    return a.data();
}

// The data of an array the call writes into: the caller's own, of type T, contiguous and writeable
// (never a converted copy, which would swallow the writes).
template <class T>
T *in_place(py::array &a, const char *name) {
    if (!py::isinstance<py::array_t<T>>(a) || !(a.flags() & py::array::c_style) || !a.writeable())
        throw std::invalid_argument(std::string(name) + " must be a writeable C-contiguous array of " +
                                    py::str(py::dtype::of<T>()).cast<std::string>());
    return static_cast<T *>(a.mutable_data());
}

py::array_t<bool> as_bool(const std::vector<uint8_t> &v) {
    py::array_t<bool> out((py::ssize_t)v.size());
    auto *o = out.mutable_data();
    for (size_t i = 0; i < v.size(); i++) o[i] = v[i] != 0;
    return out;
}

// The checker's view of a robot at a base pose in a world: prune_eval.collision packs the arrays.
class Kernel {
  public:
    Kernel(arr<double> q_lo, arr<double> q_hi, arr<double> base34, arr<double> step_origin, arr<int64_t> step_joint,
           arr<double> sph_c, arr<double> sph_r, arr<int64_t> frame_start, arr<double> bs_c, arr<double> bs_r,
           arr<int64_t> self_pairs, arr<double> cl_c, arr<double> cl_r, arr<int64_t> cl_start,
           arr<int64_t> frame_cl_start, arr<double> caps, arr<double> tree_box, arr<double> grid_lo, arr<int64_t> dims,
           arr<uint8_t> cell_dist_q, arr<int32_t> cell_start, arr<int32_t> cell_items, arr<double> stand,
           arr<int64_t> pair_table, arr<int64_t> table_joint, arr<double> table_lo, arr<double> table_inv_step,
           arr<int64_t> table_dims, arr<int64_t> table_start, arr<uint8_t> table_free, double cell_m,
           double dist_quantum, double ground_z, int64_t first_vs_ground, int64_t first_vs_stand) {
        Ctx &c = ctx_;
        c.dof = q_lo.size();
        c.n_steps = step_origin.ndim() == 3 ? step_origin.shape(0) : 0;
        c.n_frames = frame_start.size() - 1;
        c.n_pairs = self_pairs.ndim() == 2 ? self_pairs.shape(0) : 0;
        c.n_caps = caps.ndim() == 2 ? caps.shape(0) : 0;
        const py::ssize_t dof = c.dof, steps = c.n_steps, frames = c.n_frames;
        const py::ssize_t spheres = sph_r.size(), clusters = cl_r.size();
        if (dof > MAX_DOF || frames > MAX_FRAMES || frames < 1 || spheres > MAX_SPHERES || clusters > MAX_CLUSTERS)
            throw std::invalid_argument("the robot model is larger than the compiled checker holds (" +
                                        std::to_string(frames) + " frames, " + std::to_string(clusters) +
                                        " clusters, " + std::to_string(spheres) + " spheres, " + std::to_string(dof) +
                                        " joints)");
        c.q_lo = field(q_lo, "q_lo", {dof});
        c.q_hi = field(q_hi, "q_hi", {dof});
        c.base34 = field(base34, "base34", {3, 4});
        c.step_origin = field(step_origin, "step_origin", {steps, 3, 4});
        c.step_joint = field(step_joint, "step_joint", {steps});
        c.sph_c = field(sph_c, "sph_c", {spheres, 3});
        c.sph_r = field(sph_r, "sph_r", {spheres});
        c.frame_start = field(frame_start, "frame_start", {frames + 1});
        c.bs_c = field(bs_c, "bs_c", {frames, 3});
        c.bs_r = field(bs_r, "bs_r", {frames});
        c.self_pairs = field(self_pairs, "self_pairs", {c.n_pairs, 2});
        c.cl_c = field(cl_c, "cl_c", {clusters, 3});
        c.cl_r = field(cl_r, "cl_r", {clusters});
        c.cl_start = field(cl_start, "cl_start", {clusters + 1});
        c.frame_cl_start = field(frame_cl_start, "frame_cl_start", {frames + 1});
        c.caps = field(caps, "caps", {c.n_caps, 8});
        c.tree_box = field(tree_box, "tree_box", {6});
        c.grid_lo = field(grid_lo, "grid_lo", {3});
        const int64_t *d = field(dims, "dims", {3});
        const py::ssize_t cells = d[0] * d[1] * d[2];
        c.cell_dist_q = field(cell_dist_q, "cell_dist_q", {cells});
        c.cell_start = field(cell_start, "cell_start", {cells + 1});
        c.cell_items = field(cell_items, "cell_items", {-1});
        c.stand = field(stand, "stand", {6});
        c.pair_table = field(pair_table, "pair_table", {c.n_pairs});
        const py::ssize_t tables = table_joint.ndim() == 2 ? table_joint.shape(0) : 0;
        c.table_joint = field(table_joint, "table_joint", {tables, 2});
        c.table_lo = field(table_lo, "table_lo", {tables, 2});
        c.table_inv_step = field(table_inv_step, "table_inv_step", {tables, 2});
        c.table_dims = field(table_dims, "table_dims", {tables, 2});
        c.table_start = field(table_start, "table_start", {tables + 1});
        c.table_free = field(table_free, "table_free", {tables ? c.table_start[tables] : 0});
        for (int64_t p = 0; p < c.n_pairs; p++)
            if (c.pair_table[p] < -1 || c.pair_table[p] >= tables)
                throw std::invalid_argument("pair_table names a table that is not there");
        for (py::ssize_t t = 0; t < tables; t++) {
            for (int k = 0; k < 2; k++)
                if (c.table_joint[2 * t + k] < 0 || c.table_joint[2 * t + k] >= dof || c.table_dims[2 * t + k] < 1)
                    throw std::invalid_argument("a self-pair table's joints or cells are out of range");
            if ((t == 0 && c.table_start[0] != 0) ||
                c.table_start[t + 1] - c.table_start[t] != c.table_dims[2 * t] * c.table_dims[2 * t + 1])
                throw std::invalid_argument("a self-pair table's cells do not match its dims");
        }
        for (int a = 0; a < 3; a++) c.dims_m1[a] = (double)(d[a] - 1);
        c.inv_cell = 1.0 / cell_m;
        c.cell_m = cell_m;
        c.dist_quantum = dist_quantum;
        c.ground_z = ground_z;
        c.first_vs_ground = first_vs_ground;
        c.first_vs_stand = first_vs_stand;
        // a ball of negative radius (a capsule the checker ignores) keeps the world on the grid
        bool all_balls = c.n_caps <= FEW_BALLS;
        for (int64_t k = 0; k < c.n_caps && all_balls; k++) {
            const double *cap = c.caps + 8 * k;
            all_balls = cap[0] == cap[3] && cap[1] == cap[4] && cap[2] == cap[5] && cap[6] == cap[7] && cap[6] > 0;
        }
        for (int64_t k = 0; k < c.n_caps && all_balls; k++)
            balls_.insert(balls_.end(), {c.caps[8 * k], c.caps[8 * k + 1], c.caps[8 * k + 2], c.caps[8 * k + 6]});
        c.n_balls = (int64_t)balls_.size() / 4;
        c.balls = balls_.data();
        keep_ = {q_lo, q_hi, base34, step_origin, step_joint, sph_c, sph_r, frame_start, bs_c, bs_r, self_pairs,
                 cl_c, cl_r, cl_start, frame_cl_start, caps, tree_box, grid_lo, dims, cell_dist_q, cell_start,
                 cell_items, stand, pair_table, table_joint, table_lo, table_inv_step, table_dims, table_start,
                 table_free};
    }

    Kernel(const Kernel &) = delete;  // ctx_ points into the kernel's own arrays
    Kernel &operator=(const Kernel &) = delete;

    int64_t dof() const { return ctx_.dof; }

    py::array_t<bool> configs_valid(const arr<double> &q) const {
        const double *p = field(q, "q", {-1, ctx_.dof});
        std::vector<uint8_t> out(q.shape(0));
        {
            py::gil_scoped_release free;
            Scratch S;
            ::configs_valid(&ctx_, p, q.shape(0), out.data(), S);
        }
        return as_bool(out);
    }

    // One configuration into a one-element buffer, without allocating: the OMPL callback's path.
    bool config_valid(const arr<double> &q) const {
        const double *p = field(q, "q", {ctx_.dof});
        uint8_t ok;
        Scratch S;
        ::configs_valid(&ctx_, p, 1, &ok, S);
        return ok != 0;
    }

    py::array_t<bool> motions_valid(const arr<double> &q0, const arr<double> &q1, double states_per_rad) const {
        const double *a = field(q0, "q0", {-1, ctx_.dof});
        const double *b = field(q1, "q1", {q0.shape(0), ctx_.dof});
        std::vector<uint8_t> out(q0.shape(0));
        {
            py::gil_scoped_release free;
            ::motions_valid(&ctx_, a, b, q0.shape(0), states_per_rad, out.data());
        }
        return as_bool(out);
    }

    py::array_t<bool> tools_free(const arr<double> &T_world_frame, int64_t s0, int64_t s1) const {
        const double *T = field(T_world_frame, "T_world_frame", {-1, 3, 4});
        if (s0 < 0 || s1 > ctx_.frame_start[ctx_.n_frames] || s0 > s1)
            throw std::invalid_argument("sphere range out of bounds");
        std::vector<uint8_t> out(T_world_frame.shape(0));
        {
            py::gil_scoped_release free;
            ::tools_free(&ctx_, T, T_world_frame.shape(0), s0, s1, out.data());
        }
        return as_bool(out);
    }

    std::pair<int64_t, py::array_t<bool>> check_ends(const arr<double> &start, const arr<double> &goals,
                                                     double states_per_rad, bool try_direct) const {
        const double *s = field(start, "start", {ctx_.dof});
        const double *g = field(goals, "goals", {-1, ctx_.dof});
        std::vector<uint8_t> ok(goals.shape(0));
        int64_t code;
        {
            py::gil_scoped_release free;
            code = ::check_ends(&ctx_, s, g, goals.shape(0), states_per_rad, try_direct, ok.data());
        }
        return {code, as_bool(ok)};
    }

    PlanOutcome plan(const arr<double> &start, const arr<double> &goals, const SearchSettings &settings,
                     uint64_t seed, double timeout_s, int64_t max_iterations, int64_t capacity,
                     int64_t chunk_iterations) const {
        const double *s = field(start, "start", {ctx_.dof});
        const double *g = field(goals, "goals", {-1, ctx_.dof});
        if (chunk_iterations < 1) throw std::invalid_argument("chunk_iterations must be at least 1");
        py::gil_scoped_release free;
        return ::plan(&ctx_, s, g, goals.shape(0), settings, seed, timeout_s, max_iterations, capacity,
                      chunk_iterations);
    }

    // A search to step from Python (the tests watch it iteration by iteration).
    Search search(const arr<double> &start, const arr<double> &goals, const SearchSettings &settings, uint64_t seed,
                  int64_t capacity) const {
        const double *s = field(start, "start", {ctx_.dof});
        const double *g = field(goals, "goals", {-1, ctx_.dof});
        return Search(&ctx_, s, g, goals.shape(0), settings, seed, capacity);
    }

  private:
    Ctx ctx_{};
    std::vector<py::array> keep_;
    std::vector<double> balls_;
};

}  // namespace

#ifndef FASTCHECK_MODULE
#error "setup.py names the module of each build (FASTCHECK_MODULE)"
#endif

PYBIND11_MODULE(FASTCHECK_MODULE, m) {
    m.doc() = "The compiled collision checker and RRT-Connect loop of prune_eval (one SIMD build).";
    m.def("simd_level", &simd_level, "The SIMD level this build was compiled for (4, 3 or 1).");
    m.def("cpu_level", &cpu_level, "The highest SIMD level the running CPU has (4, 3 or 1).");
    m.attr("FEW_BALLS") = FEW_BALLS;
    py::class_<SearchSettings>(m, "SearchSettings", py::module_local(),
                               "RRT-Connect's settings (prune_eval.plan.rrtc.RRTCConfig's fields of the same names).")
        .def(py::init<>())
        .def_readwrite("range_rad", &SearchSettings::range_rad)
        .def_readwrite("states_per_rad", &SearchSettings::states_per_rad)
        .def_readwrite("dynamic_domain", &SearchSettings::dynamic_domain)
        .def_readwrite("domain_radius_rad", &SearchSettings::domain_radius_rad)
        .def_readwrite("domain_alpha", &SearchSettings::domain_alpha)
        .def_readwrite("domain_min_radius_rad", &SearchSettings::domain_min_radius_rad)
        .def_readwrite("balance", &SearchSettings::balance)
        .def_readwrite("tree_ratio", &SearchSettings::tree_ratio)
        .def_readwrite("connect_from_new", &SearchSettings::connect_from_new);
    py::class_<PlanOutcome>(m, "PlanOutcome", py::module_local(), "One RRT-Connect query's outcome (Kernel.plan).")
        .def_readonly("status", &PlanOutcome::status, "1 solved, 0 out of time or iterations, -3 invalid start, "
                                                      "-2 no valid goal")
        .def_readonly("goal_index", &PlanOutcome::goal_index, "the goal reached, a row of the goals (-1 unless solved)")
        .def_readonly("iterations", &PlanOutcome::iterations, "0 where the straight motion solved it")
        .def_readonly("seconds", &PlanOutcome::seconds, "the call's own clock: the ends' checks, the search and the "
                                                        "raw path, from inside the compiled code (s)")
        .def_property_readonly("path", [](const PlanOutcome &o) {
            return py::array_t<double>({(py::ssize_t)(o.path.size() / o.dof), (py::ssize_t)o.dof}, o.path.data());
        }, "(nodes, dof) the raw path, start to goal; no rows unless solved");
    py::class_<Search>(m, "Search", py::module_local(), "An RRT-Connect search in progress (Kernel.search).")
        .def("run", [](Search &s, int64_t iterations) {
            py::gil_scoped_release free;
            return s.run(iterations, std::numeric_limits<double>::infinity(), iterations > 0 ? iterations : 1,
                         std::chrono::steady_clock::now());
        }, py::arg("iterations"), "Up to `iterations` more iterations: 1 once the trees have met, else 0.")
        .def_property_readonly("counts", [](const Search &s) {
            return py::array_t<int64_t>(3, s.counts());
        }, "(3,) the start tree's nodes, the goal tree's, the iterations so far.")
        .def_property_readonly("turn", &Search::turn, "The tree that extends next (0: the start tree).")
        .def("radius", [](const Search &s, int tree) {
            if (tree != 0 && tree != 1) throw std::invalid_argument("tree must be 0 (start) or 1 (goal)");
            return py::array_t<double>(s.counts()[tree], s.radius(tree));
        }, py::arg("tree"), "The dynamic-domain radius of each of a tree's nodes (+inf: unbounded).");
    m.def("fk", [](const arr<double> &q, const arr<double> &base34, const arr<double> &step_origin,
                   const arr<int64_t> &step_joint) {
        const py::ssize_t steps = step_origin.ndim() == 3 ? step_origin.shape(0) : 0;
        const int64_t *sj = field(step_joint, "step_joint", {steps});
        const double *so = field(step_origin, "step_origin", {steps, 3, 4});
        const double *b = field(base34, "base34", {3, 4});
        const double *qs = field(q, "q", {-1, -1});
        const py::ssize_t n = q.shape(0), dof = q.shape(1);
        for (py::ssize_t k = 0; k < steps; k++)
            if (sj[k] >= dof) throw std::invalid_argument("step_joint names a joint beyond q's columns");
        py::array_t<double> out({n, steps + 1, (py::ssize_t)3, (py::ssize_t)4});
        double *o = out.mutable_data();
        {
            py::gil_scoped_release free;
            for (py::ssize_t i = 0; i < n; i++) frames_into(qs + i * dof, b, so, sj, steps, o + i * 12 * (steps + 1));
        }
        return out;
    }, py::arg("q"), py::arg("base34"), py::arg("step_origin"), py::arg("step_joint"),
       "(N, F, 3, 4) frames of (N, dof) configurations; frame 0 is the base.");
    m.def("refine_dls", [](py::array q, const arr<double> &T_target, int64_t steps, double damping,
                           const arr<double> &q_lo, const arr<double> &q_hi, const arr<double> &step_origin,
                           const arr<int64_t> &step_joint, int64_t frozen, double done_m, double done_rad,
                           int64_t give_up_step, double give_up_m) {
        double *qs = in_place<double>(q, "q");
        if (q.ndim() != 2) throw std::invalid_argument("q must have shape (N, dof)");
        const py::ssize_t n = q.shape(0), dof = q.shape(1);
        const py::ssize_t n_steps = step_origin.ndim() == 3 ? step_origin.shape(0) : 0;
        const double *T = field(T_target, "T_target", {n, 4, 4});
        const double *lo = field(q_lo, "q_lo", {dof}), *hi = field(q_hi, "q_hi", {dof});
        const double *so = field(step_origin, "step_origin", {n_steps, 3, 4});
        const int64_t *sj = field(step_joint, "step_joint", {n_steps});
        int64_t joints = 0;
        for (py::ssize_t k = 0; k < n_steps; k++) joints += sj[k] >= 0;
        if (joints != dof) throw std::invalid_argument("q's columns must be the model's joints");
        py::array_t<double> pos(n), ang(n);
        double *p = pos.mutable_data(), *a = ang.mutable_data();
        {
            py::gil_scoped_release free;
            refine_dls(qs, T, n, dof, steps, damping, lo, hi, so, sj, n_steps, frozen, done_m, done_rad, give_up_step,
                       give_up_m, p, a);
        }
        return std::make_pair(pos, ang);
    }, py::arg("q"), py::arg("T_target"), py::arg("steps"), py::arg("damping"), py::arg("q_lo"), py::arg("q_hi"),
       py::arg("step_origin"), py::arg("step_joint"), py::arg("frozen") = -1, py::arg("done_m") = 0.0,
       py::arg("done_rad") = 0.0, py::arg("give_up_step") = -1, py::arg("give_up_m") = INFINITY,
       "Damped least squares on each row of q towards its pose, in place; (position, angle) errors.");
    m.def("capsule_distances", [](const arr<double> &points, const arr<double> &caps) {
        const double *p = field(points, "points", {-1, 3});
        const py::ssize_t nc = caps.ndim() == 2 ? caps.shape(0) : 0;
        const double *c = field(caps, "caps", {nc, 8});
        py::array_t<double> out({points.shape(0), nc});
        double *o = out.mutable_data();
        {
            py::gil_scoped_release free;
            for (py::ssize_t i = 0; i < points.shape(0); i++)
                for (py::ssize_t k = 0; k < nc; k++)
                    o[i * nc + k] = capsule_distance(p[3 * i], p[3 * i + 1], p[3 * i + 2], c + 8 * k);
        }
        return out;
    }, py::arg("points"), py::arg("caps"), "(P, C) signed distances from points to round cones (negative inside).");
    m.def("build_grid", [](const arr<double> &caps, const arr<double> &lo, double cell_m, const arr<int64_t> &dims,
                           double reach_m, double dist_cap_m) {
        const py::ssize_t nc = caps.ndim() == 2 ? caps.shape(0) : 0;
        const double *c = field(caps, "caps", {nc, 8});
        const double *l = field(lo, "lo", {3});
        const int64_t *d = field(dims, "dims", {3});
        std::vector<double> dist;
        std::vector<int64_t> counts;
        std::vector<int32_t> items;
        {
            py::gil_scoped_release free;
            build_grid(c, nc, l, cell_m, d, reach_m, dist_cap_m, dist, counts, items);
        }
        return py::make_tuple(py::array_t<double>(dist.size(), dist.data()),
                              py::array_t<int64_t>(counts.size(), counts.data()),
                              py::array_t<int32_t>(items.size(), items.data()));
    }, py::arg("caps"), py::arg("lo"), py::arg("cell_m"), py::arg("dims"), py::arg("reach_m"), py::arg("dist_cap_m"),
       "Per cell: the distance to the capsules (capped) and, as CSR, the capsules within reach_m.");
    py::class_<Kernel>(m, "Kernel")
        .def(py::init<arr<double>, arr<double>, arr<double>, arr<double>, arr<int64_t>, arr<double>, arr<double>,
                      arr<int64_t>, arr<double>, arr<double>, arr<int64_t>, arr<double>, arr<double>, arr<int64_t>,
                      arr<int64_t>, arr<double>, arr<double>, arr<double>, arr<int64_t>, arr<uint8_t>, arr<int32_t>,
                      arr<int32_t>, arr<double>, arr<int64_t>, arr<int64_t>, arr<double>, arr<double>, arr<int64_t>,
                      arr<int64_t>, arr<uint8_t>, double, double, double, int64_t, int64_t>(),
             py::kw_only(), py::arg("q_lo"), py::arg("q_hi"), py::arg("base34"), py::arg("step_origin"),
             py::arg("step_joint"), py::arg("sph_c"), py::arg("sph_r"), py::arg("frame_start"), py::arg("bs_c"),
             py::arg("bs_r"), py::arg("self_pairs"), py::arg("cl_c"), py::arg("cl_r"), py::arg("cl_start"),
             py::arg("frame_cl_start"), py::arg("caps"), py::arg("tree_box"), py::arg("grid_lo"), py::arg("dims"),
             py::arg("cell_dist_q"), py::arg("cell_start"), py::arg("cell_items"), py::arg("stand"),
             py::arg("pair_table"), py::arg("table_joint"), py::arg("table_lo"), py::arg("table_inv_step"),
             py::arg("table_dims"), py::arg("table_start"), py::arg("table_free"),
             py::arg("cell_m"), py::arg("dist_quantum"), py::arg("ground_z"), py::arg("first_vs_ground"),
             py::arg("first_vs_stand"))
        .def_property_readonly("dof", &Kernel::dof)
        .def("configs_valid", &Kernel::configs_valid, py::arg("q"))
        .def("config_valid", &Kernel::config_valid, py::arg("q"))
        .def("motions_valid", &Kernel::motions_valid, py::arg("q0"), py::arg("q1"), py::arg("states_per_rad"))
        .def("tools_free", &Kernel::tools_free, py::arg("T_world_frame"), py::arg("s0"), py::arg("s1"))
        .def("check_ends", &Kernel::check_ends, py::arg("start"), py::arg("goals"), py::arg("states_per_rad"),
             py::arg("try_direct"))
        .def("plan", &Kernel::plan, py::arg("start"), py::arg("goals"), py::arg("settings"), py::arg("seed"),
             py::arg("timeout_s"), py::arg("max_iterations"), py::arg("capacity"), py::arg("chunk_iterations"),
             "A whole RRT-Connect query (the ends, the straight motion, the search): a PlanOutcome.")
        .def("search", &Kernel::search, py::keep_alive<0, 1>(), py::arg("start"), py::arg("goals"),
             py::arg("settings"), py::arg("seed"), py::arg("capacity"),
             "An RRT-Connect search over these ends, to step with Search.run.");
}
