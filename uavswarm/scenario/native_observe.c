/* The observations and the global state of uavswarm.scenario.observe in one pass, in C.
 *
 * Exactly the arithmetic of the PyTorch reference (observe._observe_and_state_torch): the same
 * float32 products in the same order, distances as sqrt(dx*dx + dy*dy) compared with the
 * observer's range, and masks applied as selects (ops.mask_zero): a masked value becomes a zero
 * with its own sign, which is what a product by 0.0 gives for a finite value, while a masked
 * NaN or inf becomes +-0.0 instead of NaN. cos and sin of the headings are taken by PyTorch and passed in, so
 * that they are PyTorch's own values. Built with -ffp-contract=off: no fused multiply-add.
 * uavswarm/scenario/native.py compiles and loads this file; the tests compare both paths bit
 * for bit.
 *
 * Layouts (battles first, all contiguous; bool as one byte, 0 or 1): see observe.py.
 */
#include <math.h>
#include <stdint.h>

/* x where m (0 or 1) holds, else a zero with the sign of x, i.e. copysignf(0, x): never a
 * product (NaN * 0 is NaN). Branch-free: the bits of x AND all ones, or AND the sign bit alone
 * (a data-dependent branch per value would be mispredicted half the time). */
static inline float mask_zero(int m, float x) {
    union { float f; uint32_t u; } v = {x};
    v.u &= 0x80000000u | (0u - (uint32_t)m);
    return v.f;
}

#define U 7
#define ND 4
#define NA 3
#define F 3
#define OWN 15
#define OTHER 9
#define FU 6
#define OBS (OWN + (U - 1) * OTHER + F * FU)
#define USTATE 8
#define FSTATE 8
#define STATE (U * USTATE + F * FSTATE + 6 + 1)

typedef struct {
    float scale;          /* 1 / map_size */
    float inv_v_max;      /* 1 / v_max */
    float inv_arm;        /* 1 / max(arm_per_uav, 1) */
    float inv_atg;        /* 1 / max(atg_per_uav, 1) */
    float inv_max_steps;  /* 1 / max_steps */
    float inv_salvo;      /* 1 / salvo_max */
    float sam_missiles;   /* max(sam_missiles, 1), a divisor */
    float slots;          /* S, a divisor */
    int64_t n_slots;      /* S */
} Params;

typedef struct {
    const float *pos, *cos_h, *sin_h, *speed, *last;  /* (B,U,2) (B,U) (B,U) (B,U) (B,U,3) */
    const uint8_t *alive;                             /* (B,U) */
    const int64_t *arm, *atg, *step;                  /* (B,3) (B,3) (B,) */
    const float *cp_pos, *ap_pos;                     /* (B,2) */
    const uint8_t *cp_destroyed, *ap_destroyed;       /* (B,) */
    const float *fu_pos;                              /* (B,F,2) */
    const uint8_t *radar_on, *radar_destroyed, *known, *alerted;  /* (B,F) */
    const int64_t *sam_left, *sam_launched;           /* (B,F) */
    const uint8_t *missile_active;                    /* (B,F,S) */
    const float *uav_range;                           /* (U,) */
} Inputs;

void uavswarm_observe(const Inputs *in, const Params *p, int64_t b0, int64_t b1, float *obs, float *gstate) {
    const float s = p->scale;
    for (int64_t b = b0; b < b1; b++) {
        const float *pos = in->pos + b * U * 2;
        const float *ch = in->cos_h + b * U, *sh = in->sin_h + b * U, *sp = in->speed + b * U;
        const float *last = in->last + b * U * 3;
        const uint8_t *alive = in->alive + b * U;
        float feat[U][OTHER];
        for (int j = 0; j < U; j++) {
            feat[j][0] = 1.0f;
            feat[j][1] = pos[2 * j] * s;
            feat[j][2] = pos[2 * j + 1] * s;
            feat[j][3] = ch[j];
            feat[j][4] = sh[j];
            feat[j][5] = sp[j] * p->inv_v_max;
            feat[j][6] = last[3 * j];
            feat[j][7] = last[3 * j + 1];
            feat[j][8] = last[3 * j + 2];
        }
        const float step_frac = (float)in->step[b] * p->inv_max_steps;
        float strategic[6];
        strategic[0] = in->cp_pos[2 * b] * s;
        strategic[1] = in->cp_pos[2 * b + 1] * s;
        strategic[2] = in->cp_destroyed[b] ? 1.0f : 0.0f;
        strategic[3] = in->ap_pos[2 * b] * s;
        strategic[4] = in->ap_pos[2 * b + 1] * s;
        strategic[5] = in->ap_destroyed[b] ? 1.0f : 0.0f;

        /* fire units as red knows them (zeros where not located), before the observer's mask */
        const float *fpos = in->fu_pos + b * F * 2;
        const uint8_t *on = in->radar_on + b * F, *dead = in->radar_destroyed + b * F;
        const uint8_t *known = in->known + b * F, *alerted = in->alerted + b * F;
        const int64_t *launched = in->sam_launched + b * F, *sam_left = in->sam_left + b * F;
        float fu[F * FU];
        for (int k = 0; k < F; k++) {
            const int kn = known[k] != 0;
            float *r = fu + k * FU;
            r[0] = mask_zero(kn, 1.0f);
            r[1] = mask_zero(kn, fpos[2 * k] * s);
            r[2] = mask_zero(kn, fpos[2 * k + 1] * s);
            r[3] = mask_zero(kn, on[k] && !dead[k] ? 1.0f : 0.0f);
            r[4] = mask_zero(kn, (float)launched[k] * p->inv_salvo);
            r[5] = mask_zero(kn, dead[k] ? 1.0f : 0.0f);
        }

        float *o = obs + b * U * OBS;
        float *g = gstate + b * STATE;
        for (int i = 0; i < U; i++, o += OBS) {
            const int a = alive[i] != 0;
            float arm = 0.0f, atg = 0.0f;
            if (i >= ND) {
                arm = (float)in->arm[b * NA + i - ND] * p->inv_arm;
                atg = (float)in->atg[b * NA + i - ND] * p->inv_atg;
            }
            o[0] = mask_zero(a, feat[i][1]);
            o[1] = mask_zero(a, feat[i][2]);
            o[2] = mask_zero(a, feat[i][3]);
            o[3] = mask_zero(a, feat[i][4]);
            o[4] = mask_zero(a, feat[i][5]);
            o[5] = mask_zero(a, arm);
            o[6] = mask_zero(a, atg);
            o[7] = mask_zero(a, 1.0f);
            o[8] = mask_zero(a, step_frac);
            for (int c = 0; c < 6; c++) o[9 + c] = mask_zero(a, strategic[c]);
            for (int c = 0; c < USTATE; c++) g[i * USTATE + c] = o[c];

            const float xi = pos[2 * i], yi = pos[2 * i + 1], range = in->uav_range[i];
            float *slot = o + OWN;
            for (int j = 0; j < U; j++) {
                if (j == i) continue;
                const float dx = xi - pos[2 * j], dy = yi - pos[2 * j + 1];
                const float d = sqrtf(dx * dx + dy * dy);
                const int vis = (d <= range) & (alive[j] != 0) & a;  /* a NaN distance compares false */
                for (int c = 0; c < OTHER; c++) slot[c] = mask_zero(vis, feat[j][c]);
                slot += OTHER;
            }
            for (int c = 0; c < F * FU; c++) slot[c] = mask_zero(a, fu[c]);
        }

        /* global state: the UAV columns were written above; fire units, strategic, step */
        float *gf = g + U * USTATE;
        const uint8_t *active = in->missile_active + b * F * p->n_slots;
        for (int k = 0; k < F; k++, gf += FSTATE) {
            int64_t n_active = 0;
            for (int64_t m = 0; m < p->n_slots; m++) n_active += active[k * p->n_slots + m];
            gf[0] = fpos[2 * k] * s;
            gf[1] = fpos[2 * k + 1] * s;
            gf[2] = on[k] ? 1.0f : 0.0f;
            gf[3] = dead[k] ? 1.0f : 0.0f;
            gf[4] = known[k] ? 1.0f : 0.0f;
            gf[5] = alerted[k] ? 1.0f : 0.0f;
            gf[6] = (float)sam_left[k] / p->sam_missiles;
            gf[7] = (float)n_active / p->slots;
        }
        for (int c = 0; c < 6; c++) gf[c] = strategic[c];
        gf[6] = step_frac;
    }
}
