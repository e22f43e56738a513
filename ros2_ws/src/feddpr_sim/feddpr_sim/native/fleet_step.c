/* FleetWorld.step in C: the same operations, operands and order as the numpy code in
 * world.py (and ObservationBuilder.build in observation.py), so the results are the same
 * bits; tests/sim/test_native_step.py compares the two on every output.
 *
 * Three numpy primitives are written out as numpy computes them:
 * - |z| of a complex128 (numpy's SIMD loop): larger * sqrt(fma(r, r, 1)), r = smaller/larger;
 * - complex * real: the real operand is cast to (x + 0i) and multiplied as complex numbers;
 * - complex / complex: Smith's algorithm.
 * The rest is IEEE-754 +, -, *, /, sqrt and libm's hypot, in double precision, compiled with
 * floating-point contraction off (no implicit FMA).
 *
 * The world calls this only where every row reduction it would otherwise do is exact
 * (step_s == 1 and integer-valued AoI and backlog, see FleetWorld._bind_native), so
 * the order of those sums does not matter.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Scalar parameters, in the order of world.py's _NATIVE_DOUBLES / _NATIVE_INTS. */
enum {
    D_MAX_SPEED, D_MAP_SIZE, D_TINY_MOVE, D_INDUCED_COEFF, D_BLADE_COEFF, D_INDUCED_W,
    D_BLADE_W, D_UE_DATA, D_SERVICE_KB, D_INV_NUM_UES, D_W_TASK, D_W_ENERGY, D_W_AOI,
    D_W_COLLISION, D_POS_SCALE, D_INV_MAP, D_INV_SPEED, D_INV_AOI, D_INV_STEPS, D_COUNT
};
enum {
    I_J, I_N, I_M, I_K, I_TAKE, I_K_MAX, I_BACKLOG, I_PAD_MASK, I_OBS_DIM, I_OFF_POS,
    I_OFF_VEL, I_OFF_HW, I_OFF_TIME, I_OFF_REL, I_OFF_AOI, I_OFF_COV, I_OFF_OBST, I_COUNT
};

/* numpy's complex absolute value (float64 SIMD loop), finite and non-finite inputs. */
static inline double np_cabs(double re, double im)
{
    double a = fabs(re), b = fabs(im);
    const int a_inf = isinf(a), b_inf = isinf(b);
    if (a_inf) b = INFINITY;
    if (b_inf) a = INFINITY;
    const int a_nan = isnan(a), b_nan = isnan(b);
    if (a_nan) b = NAN;
    if (b_nan) a = NAN;
    const double larger = a > b ? a : b, smaller = b < a ? b : a;
    const double ratio = (larger == 0.0 || isinf(smaller)) ? 0.0 : smaller / larger;
    return sqrt(fma(ratio, ratio, 1.0)) * larger;
}

/* (re + i im) * (s + 0i), as numpy multiplies after casting the real operand. */
static inline void np_cmul_real(double *re, double *im, double s)
{
    const double r = *re, i = *im;
    *re = r * s - i * 0.0;
    *im = r * 0.0 + i * s;
}

/* (ar + i ai) / (br + i bi), numpy's complex division (Smith). */
static inline void np_cdiv(double ar, double ai, double br, double bi, double *qr, double *qi)
{
    const double abs_br = fabs(br), abs_bi = fabs(bi);
    if (abs_br >= abs_bi) {
        if (abs_br == 0.0 && abs_bi == 0.0) {
            *qr = ar / abs_br;
            *qi = ai / abs_br;
        } else {
            const double rat = bi / br, scl = 1.0 / (br + bi * rat);
            *qr = (ar + ai * rat) * scl;
            *qi = (ai - ar * rat) * scl;
        }
    } else {
        const double rat = br / bi, scl = 1.0 / (bi + br * rat);
        *qr = (ar * rat + ai) * scl;
        *qi = (ai * rat - ar) * scl;
    }
}

static inline double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static inline double np_minimum(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

typedef struct {
    Py_buffer view;
    int held;
} Buf;

static int get_buf(PyObject *obj, Buf *b, Py_ssize_t min_len, int writable, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) < 0) return -1;
    b->held = 1;
    if (b->view.len < min_len) {
        PyErr_Format(PyExc_ValueError, "native fleet step: %s holds %zd bytes, needs %zd",
                     name, b->view.len, min_len);
        return -1;
    }
    return 0;
}

#define N_STATIC 17
#define N_CALL 10

/* step(static_tuple, action, old_pos, old_vel, new_pos, new_vel, rows, num_served,
 *      collision, served, obs, step_index_after) -> None
 * static_tuple: (dparams, iparams, max_accel, coverage, parasite, ue_c, obst_c, obst_r,
 *                sort_radii, radius_feature, pad_mask, hw_feats, aoi, served_ever, backlog,
 *                sums, num_collisions) */
static PyObject *fleet_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2 + N_CALL) {
        PyErr_SetString(PyExc_TypeError, "step takes 12 arguments");
        return NULL;
    }
    PyObject *statics = args[0];
    if (!PyTuple_Check(statics) || PyTuple_GET_SIZE(statics) != N_STATIC) {
        PyErr_SetString(PyExc_TypeError, "step: bad static tuple");
        return NULL;
    }
    long long step_after = PyLong_AsLongLong(args[N_CALL + 1]);
    if (step_after == -1 && PyErr_Occurred()) return NULL;

    Buf sb[N_STATIC], cb[N_CALL];
    memset(sb, 0, sizeof sb);
    memset(cb, 0, sizeof cb);
    PyObject *result = NULL;

    if (get_buf(PyTuple_GET_ITEM(statics, 0), &sb[0], D_COUNT * 8, 0, "dparams") < 0 ||
        get_buf(PyTuple_GET_ITEM(statics, 1), &sb[1], I_COUNT * 8, 0, "iparams") < 0)
        goto done;
    const double *dp = (const double *)sb[0].view.buf;
    const int64_t *ip = (const int64_t *)sb[1].view.buf;
    const Py_ssize_t J = ip[I_J], N = ip[I_N], M = ip[I_M], K = ip[I_K], TAKE = ip[I_TAKE];
    const Py_ssize_t K_MAX = ip[I_K_MAX], D = ip[I_OBS_DIM];
    const int backlog_rule = (int)ip[I_BACKLOG], pad_mask_on = (int)ip[I_PAD_MASK];
    if (J <= 0 || N < 0 || M <= 0 || K < 0 || TAKE < 0 || TAKE > M || TAKE > K || M > 4096) {
        PyErr_SetString(PyExc_ValueError, "native fleet step: bad sizes");
        goto done;
    }
    const Py_ssize_t s_len[N_STATIC] = {
        0, 0, J * 8, J * 8, J * 8, J * N * 16, J * M * 16, J * M * 8, J * M * 8, J * M * 8,
        pad_mask_on ? J * M * 8 : 0, J * 3 * 8, J * N * 8, J * N, J * N * 8, 5 * J * 8, J * 8};
    const int s_writable[N_STATIC] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1};
    static const char *s_names[N_STATIC] = {
        "dparams", "iparams", "max_accel", "coverage", "parasite", "ue_c", "obst_c", "obst_r",
        "sort_radii", "radius_feature", "pad_mask", "hw_feats", "aoi", "served_ever",
        "backlog", "sums", "num_collisions"};
    for (int k = 2; k < N_STATIC; k++)
        if (get_buf(PyTuple_GET_ITEM(statics, k), &sb[k], s_len[k], s_writable[k],
                    s_names[k]) < 0)
            goto done;
    const Py_ssize_t c_len[N_CALL] = {J * 16, J * 16, J * 16, J * 16, J * 16, 5 * J * 8,
                                      J * 8, J, J * N, J * D * 4};
    static const char *c_names[N_CALL] = {"action", "old_pos", "old_vel", "new_pos",
                                          "new_vel", "rows", "num_served", "collision",
                                          "served", "obs"};
    for (int k = 0; k < N_CALL; k++)
        if (get_buf(args[1 + k], &cb[k], c_len[k], k >= 3, c_names[k]) < 0) goto done;
    if (cb[0].view.itemsize != 8 || (cb[9].view.itemsize != 4)) {
        PyErr_SetString(PyExc_TypeError, "native fleet step: action must be float64, obs "
                                         "float32");
        goto done;
    }

    const double *max_accel = sb[2].view.buf, *coverage = sb[3].view.buf;
    const double *parasite = sb[4].view.buf, *ue = sb[5].view.buf, *obst = sb[6].view.buf;
    const double *obst_r = sb[7].view.buf, *sort_radii = sb[8].view.buf;
    const double *radius_feature = sb[9].view.buf;
    const double *pad_mask = pad_mask_on ? sb[10].view.buf : NULL;
    const double *hw = sb[11].view.buf;
    double *aoi = sb[12].view.buf;
    uint8_t *served_ever = sb[13].view.buf;
    double *backlog = sb[14].view.buf, *sums = sb[15].view.buf;
    int64_t *num_collisions = sb[16].view.buf;
    const double *action = cb[0].view.buf, *old_pos = cb[1].view.buf, *old_vel = cb[2].view.buf;
    double *pos = cb[3].view.buf, *vel = cb[4].view.buf, *rows = cb[5].view.buf;
    int64_t *num_served = cb[6].view.buf;
    uint8_t *collision = cb[7].view.buf, *served = cb[8].view.buf;
    float *obs = cb[9].view.buf;
    double *energy_j = rows, *data_kb = rows + J, *aoi_served_mean = rows + 2 * J;
    double *aoi_all_mean = rows + 3 * J, *reward = rows + 4 * J;

    const double max_speed = dp[D_MAX_SPEED], map_size = dp[D_MAP_SIZE];
    Py_ssize_t order[4096];
    double key[4096];

    for (Py_ssize_t j = 0; j < J; j++) {
        /* 1. action made finite (NaN -> 0, +-inf -> +-1), clipped to [-1, 1], times a_j */
        double ax = action[2 * j], ay = action[2 * j + 1];
        if (isnan(ax)) ax = 0.0;
        if (isnan(ay)) ay = 0.0;
        ax = np_minimum(np_maximum(ax, -1.0), 1.0);
        ay = np_minimum(np_maximum(ay, -1.0), 1.0);
        np_cmul_real(&ax, &ay, max_accel[j]);

        /* 2. eq. (4): v' = v + a dt (dt = 1), norm capped at V_max */
        double vx = old_vel[2 * j] + ax, vy = old_vel[2 * j + 1] + ay;
        double cap = np_maximum(np_cabs(vx, vy), max_speed);
        cap = max_speed / cap;
        np_cmul_real(&vx, &vy, cap);

        /* 3. eq. (5): clip to the area; an outward velocity component dies there */
        const double ox = old_pos[2 * j], oy = old_pos[2 * j + 1];
        const double px = ox + vx, py = oy + vy;
        const double cx = np_minimum(np_maximum(px, 0.0), map_size);
        const double cy = np_minimum(np_maximum(py, 0.0), map_size);
        /* numpy zeroes the component that left and writes the clipped position back (only
         * when some UAV left; elsewhere the clipped value is the unclipped one) */
        vel[2 * j] = cx != px ? 0.0 : vx;
        vel[2 * j + 1] = cy != py ? 0.0 : vy;
        pos[2 * j] = cx;
        pos[2 * j + 1] = cy;
    }

    for (Py_ssize_t j = 0; j < J; j++) {
        /* 4. no-fly zones: segment old -> new against every zone of the area */
        const double ox = old_pos[2 * j], oy = old_pos[2 * j + 1];
        double mx = pos[2 * j] - ox, my = pos[2 * j + 1] - oy;
        mx = mx + dp[D_TINY_MOVE];
        my = my + 0.0;
        const double move_len = np_cabs(mx, my);
        int hit = 0;
        for (Py_ssize_t m = 0; m < M; m++) {
            const double fx0 = obst[2 * (j * M + m)] - ox, fy0 = obst[2 * (j * M + m) + 1] - oy;
            double fx, fy;
            np_cdiv(fx0, fy0, mx, my, &fx, &fy);
            const double along = np_minimum(np_maximum(fx, 0.0), 1.0);
            fx = fx - along;
            double dist = np_cabs(fx, fy);
            dist = dist * move_len;
            if (dist < obst_r[j * M + m]) hit = 1;
        }
        collision[j] = (uint8_t)hit;
        if (hit) {
            pos[2 * j] = ox;
            pos[2 * j + 1] = oy;
            vel[2 * j] = 0.0;
            vel[2 * j + 1] = 0.0;
        }

        /* 5. eq. (6): E = (P_b + P_i sqrt(1 / (hypot(1, x) + x)) + V^2 (c_b + c_p V)) dt */
        const double speed = np_cabs(vel[2 * j], vel[2 * j + 1]);
        const double speed_sq = speed * speed;
        const double x = speed_sq * dp[D_INDUCED_COEFF];
        double induced = hypot(1.0, x);
        induced = induced + x;
        induced = 1.0 / induced;
        induced = sqrt(induced);
        induced = induced * dp[D_INDUCED_W];
        induced = induced + dp[D_BLADE_W];
        double drag = parasite[j] * speed;
        drag = drag + dp[D_BLADE_COEFF];
        drag = drag * speed_sq;
        energy_j[j] = induced + drag;

        /* 6. eq. (7): the K_max covered UEs with the highest AoI (ties: lower index) */
        const double px = pos[2 * j], py = pos[2 * j + 1];
        uint8_t *served_row = served + j * N;
        double *aoi_row = aoi + j * N;
        int64_t count = 0;
        for (Py_ssize_t n = 0; n < N; n++) {
            const double dx = ue[2 * (j * N + n)] - px, dy = ue[2 * (j * N + n) + 1] - py;
            const int covered = np_cabs(dx, dy) <= coverage[j];
            served_row[n] = (uint8_t)covered;
            count += covered;
        }
        num_served[j] = count;
        /* observation fields of the UEs use the covered set (before the K_max cut) */
        float *o = obs + j * D;
        for (Py_ssize_t n = 0; n < N; n++) {
            const double dx = ue[2 * (j * N + n)] - px, dy = ue[2 * (j * N + n) + 1] - py;
            o[ip[I_OFF_REL] + 2 * n] = (float)(dx * dp[D_INV_MAP]);
            o[ip[I_OFF_REL] + 2 * n + 1] = (float)(dy * dp[D_INV_MAP]);
            o[ip[I_OFF_COV] + n] = served_row[n] ? 1.0f : 0.0f;
        }
    }

    /* The K_max cut applies to every row once any row has more covered UEs than K_max. */
    int64_t most = 0;
    for (Py_ssize_t j = 0; j < J; j++) most = num_served[j] > most ? num_served[j] : most;
    if (most > K_MAX) {
        for (Py_ssize_t j = 0; j < J; j++) {
            uint8_t *served_row = served + j * N;
            const double *aoi_row = aoi + j * N;
            if (num_served[j] <= K_MAX) continue;   /* its K_MAX first include every covered */
            Py_ssize_t picked = 0;
            uint8_t chosen[4096];
            if (N > 4096) {
                PyErr_SetString(PyExc_ValueError, "native fleet step: too many UEs");
                goto done;
            }
            memset(chosen, 0, (size_t)N);
            for (; picked < K_MAX; picked++) {
                Py_ssize_t best = -1;
                for (Py_ssize_t n = 0; n < N; n++)
                    if (served_row[n] && !chosen[n] && (best < 0 || aoi_row[n] > aoi_row[best]))
                        best = n;
                chosen[best] = 1;
            }
            memcpy(served_row, chosen, (size_t)N);
            num_served[j] = K_MAX;
        }
    }

    for (Py_ssize_t j = 0; j < J; j++) {
        uint8_t *served_row = served + j * N;
        double *aoi_row = aoi + j * N;
        uint8_t *ever_row = served_ever + j * N;
        if (backlog_rule) {
            double *backlog_row = backlog + j * N;
            double total = 0.0;
            for (Py_ssize_t n = 0; n < N; n++) {
                backlog_row[n] = backlog_row[n] + dp[D_UE_DATA];
                double processed = np_minimum(backlog_row[n], dp[D_SERVICE_KB]);
                processed = processed * (served_row[n] ? 1.0 : 0.0);
                backlog_row[n] = backlog_row[n] - processed;
                total += processed;   /* exact: integer-valued (see FleetWorld._bind_native) */
            }
            data_kb[j] = total;
        } else {
            data_kb[j] = (double)num_served[j] * dp[D_SERVICE_KB];
        }
        double served_sum = 0.0, all_sum = 0.0;
        int64_t ever = 0;
        for (Py_ssize_t n = 0; n < N; n++) {
            aoi_row[n] = aoi_row[n] + 1.0;
            if (served_row[n]) aoi_row[n] = 0.0;
            ever_row[n] = ever_row[n] | served_row[n];
            if (ever_row[n]) {
                served_sum += aoi_row[n];   /* exact: integer-valued AoI */
                ever++;
            }
            all_sum += aoi_row[n];
        }
        if (ever < 1) ever = 1;
        /* numpy's masked sum starts from 0.0; an empty set leaves it +0 */
        aoi_served_mean[j] = served_sum / (double)ever;
        aoi_all_mean[j] = all_sum * dp[D_INV_NUM_UES];

        /* 7. eq. (10), left to right */
        double r = (double)num_served[j] * dp[D_W_TASK];
        r = r - energy_j[j] * dp[D_W_ENERGY];
        r = r - aoi_served_mean[j] * dp[D_W_AOI];
        r = r - (collision[j] ? 1.0 : 0.0) * dp[D_W_COLLISION];
        reward[j] = r;

        for (int k = 0; k < 5; k++) sums[k * J + j] = sums[k * J + j] + rows[k * J + j];
        num_collisions[j] += collision[j];

        /* observation (ObservationBuilder.build): float64 features, then float32 */
        float *o = obs + j * D;
        const double px = pos[2 * j], py = pos[2 * j + 1];
        o[ip[I_OFF_POS]] = (float)(px * dp[D_POS_SCALE] - 1.0);
        o[ip[I_OFF_POS] + 1] = (float)(py * dp[D_POS_SCALE] - 1.0);
        o[ip[I_OFF_VEL]] = (float)(vel[2 * j] * dp[D_INV_SPEED]);
        o[ip[I_OFF_VEL] + 1] = (float)(vel[2 * j + 1] * dp[D_INV_SPEED]);
        for (int k = 0; k < 3; k++) o[ip[I_OFF_HW] + k] = (float)hw[3 * j + k];
        o[ip[I_OFF_TIME]] = (float)((double)step_after * dp[D_INV_STEPS]);
        for (Py_ssize_t n = 0; n < N; n++) o[ip[I_OFF_AOI] + n] = (float)(aoi_row[n] * dp[D_INV_AOI]);
        if (K > 0) {
            /* the K zones nearest by edge distance (stable: ties to the lower slot) */
            for (Py_ssize_t m = 0; m < M; m++) {
                const double dx = obst[2 * (j * M + m)] - px, dy = obst[2 * (j * M + m) + 1] - py;
                key[m] = np_cabs(dx, dy) - sort_radii[j * M + m];
                order[m] = m;
            }
            for (Py_ssize_t a = 1; a < M; a++) {   /* insertion sort: stable */
                const Py_ssize_t slot = order[a];
                const double v = key[slot];
                Py_ssize_t b = a - 1;
                while (b >= 0 && key[order[b]] > v) {
                    order[b + 1] = order[b];
                    b--;
                }
                order[b + 1] = slot;
            }
            float *slots = o + ip[I_OFF_OBST];
            for (Py_ssize_t t = 0; t < TAKE; t++) {
                const Py_ssize_t m = order[t];
                double fx = (obst[2 * (j * M + m)] - px) * dp[D_INV_MAP];
                double fy = (obst[2 * (j * M + m) + 1] - py) * dp[D_INV_MAP];
                if (pad_mask) {
                    fx = fx * pad_mask[j * M + m];
                    fy = fy * pad_mask[j * M + m];
                }
                slots[3 * t] = (float)fx;
                slots[3 * t + 1] = (float)fy;
                slots[3 * t + 2] = (float)radius_feature[j * M + m];
            }
            for (Py_ssize_t t = TAKE; t < K; t++)
                slots[3 * t] = slots[3 * t + 1] = slots[3 * t + 2] = 0.0f;
        }
    }
    Py_INCREF(Py_None);
    result = Py_None;

done:
    for (int k = 0; k < N_STATIC; k++)
        if (sb[k].held) PyBuffer_Release(&sb[k].view);
    for (int k = 0; k < N_CALL; k++)
        if (cb[k].held) PyBuffer_Release(&cb[k].view);
    return result;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))fleet_step, METH_FASTCALL,
     "One FleetWorld step (see world.py); writes the outputs in place."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fleet_native",
                                    "FleetWorld.step in C, bit-identical to the numpy path.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__fleet_native(void) { return PyModule_Create(&module); }
