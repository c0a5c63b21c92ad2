/* The egocentric input columns of uavswarm.maddpg.models in two passes: bit for bit the PyTorch code.
 *
 * egocentric_features(pos, cos_sin, targets, mask) gives, per target, (cos b, sin b, 4 d) times the
 * target's mask, where b is the target's bearing relative to the heading and d its distance:
 *   dx = tx - px, dy = ty - py, fwd = dx*c + dy*s, left = dy*c - dx*s,
 *   dist = sqrt(fwd*fwd + left*left + 1e-12), (fwd/dist, left/dist, 4*dist) * m.
 * Every operation here is one float32 operation in PyTorch's order (compiled without fused
 * multiply-adds), so the results are the same bits. The square root is PyTorch's own: its CPU
 * kernel is not the correctly rounded sqrtf (it differs in the last bit for about one value in
 * seven), so the first pass writes fwd and left into the output's feature columns and
 * fwd*fwd + left*left + 1e-12 into `sum`, the caller takes torch.sqrt of `sum`, and the second
 * pass finishes the columns from it.
 *
 * Observations: rows of obs_dim columns -> rows of obs_dim + 3*T (the row, then the command post,
 *   the airport and each fire unit; masks: the own alive column for the first two, each fire
 *   unit's known column for the others).
 * State: global state rows -> (rows, heads, 3*T): for each head its UAV's block of the state
 *   (position, cos/sin of the heading, alive last); every target is masked by that alive column.
 */
#include <stdint.h>
#include <string.h>

typedef struct {
    int64_t obs_dim, obs_pos, obs_cs, obs_alive, obs_cp, obs_ap, obs_fu, fu_dim, fu_known, fu_xy;
    int64_t state_dim, uav_dim, uav_alive, state_cp, state_ap, state_fu, fu_state_dim;
    int64_t n_fu;
} EgoLayout;

static void first(float px, float py, float c, float s, const float *tx, const float *ty, int64_t n,
                  float *out, float *sum) {
    for (int64_t k = 0; k < n; k++) {
        float dx = tx[k] - px;
        float dy = ty[k] - py;
        float a = dx * c;
        float b = dy * s;
        float fwd = a + b;
        float e = dy * c;
        float f = dx * s;
        float left = e - f;
        float ff = fwd * fwd;
        float ll = left * left;
        float q = ff + ll;
        sum[k] = q + 1e-12f;
        out[3 * k] = fwd;
        out[3 * k + 1] = left;
    }
}

static void second(const float *m, const float *dist, int64_t n, float *out) {
    for (int64_t k = 0; k < n; k++) {
        float fwd = out[3 * k], left = out[3 * k + 1], d = dist[k];
        out[3 * k] = (fwd / d) * m[k];
        out[3 * k + 1] = (left / d) * m[k];
        out[3 * k + 2] = (4.0f * d) * m[k];
    }
}

static void obs_targets(const EgoLayout *L, const float *o, float *tx, float *ty, float *m) {
    tx[0] = o[L->obs_cp]; ty[0] = o[L->obs_cp + 1]; m[0] = o[L->obs_alive];
    tx[1] = o[L->obs_ap]; ty[1] = o[L->obs_ap + 1]; m[1] = o[L->obs_alive];
    for (int64_t k = 0; k < L->n_fu; k++) {
        const float *fu = o + L->obs_fu + k * L->fu_dim;
        tx[2 + k] = fu[L->fu_xy]; ty[2 + k] = fu[L->fu_xy + 1]; m[2 + k] = fu[L->fu_known];
    }
}

static void state_targets(const EgoLayout *L, const float *st, float *tx, float *ty) {
    tx[0] = st[L->state_cp]; ty[0] = st[L->state_cp + 1];
    tx[1] = st[L->state_ap]; ty[1] = st[L->state_ap + 1];
    for (int64_t k = 0; k < L->n_fu; k++) {
        tx[2 + k] = st[L->state_fu + k * L->fu_state_dim];
        ty[2 + k] = st[L->state_fu + k * L->fu_state_dim + 1];
    }
}

void uavswarm_ego_observation(const EgoLayout *L, const float *obs, int64_t rows, float *out, float *sum,
                              const float *dist, int pass) {
    int64_t n = 2 + L->n_fu, width = L->obs_dim + 3 * n;
    float tx[16], ty[16], m[16];
    for (int64_t r = 0; r < rows; r++) {
        const float *o = obs + r * L->obs_dim;
        float *dst = out + r * width;
        obs_targets(L, o, tx, ty, m);
        if (pass == 0) {
            memcpy(dst, o, (size_t)L->obs_dim * sizeof(float));
            first(o[L->obs_pos], o[L->obs_pos + 1], o[L->obs_cs], o[L->obs_cs + 1], tx, ty, n, dst + L->obs_dim, sum + r * n);
        } else {
            second(m, dist + r * n, n, dst + L->obs_dim);
        }
    }
}

void uavswarm_ego_state(const EgoLayout *L, const float *state, int64_t rows, const int64_t *uavs, int64_t heads,
                        float *out, float *sum, const float *dist, int pass) {
    int64_t n = 2 + L->n_fu;
    float tx[16], ty[16], m[16];
    for (int64_t r = 0; r < rows; r++) {
        const float *st = state + r * L->state_dim;
        state_targets(L, st, tx, ty);
        for (int64_t h = 0; h < heads; h++) {
            const float *u = st + uavs[h] * L->uav_dim;
            int64_t at = (r * heads + h) * n;
            if (pass == 0) {
                first(u[0], u[1], u[2], u[3], tx, ty, n, out + at * 3, sum + at);
            } else {
                for (int64_t k = 0; k < n; k++) m[k] = u[L->uav_alive];
                second(m, dist + at, n, out + at * 3);
            }
        }
    }
}
