/* The observations and the global state of uavswarm.scenario.observe in one pass, in C.
 *
 * Exactly the arithmetic of the PyTorch reference (observe._observe_and_state_torch): the same
 * float32 products in the same order, distances as sqrt(dx*dx + dy*dy) compared with the
 * observer's range, and masks applied as multiplications by 1.0 or 0.0 (so a masked negative
 * value is -0.0, as there). cos and sin of the headings are taken by PyTorch and passed in, so
 * that they are PyTorch's own values. Built with -ffp-contract=off: no fused multiply-add.
 * uavswarm/scenario/native.py compiles and loads this file; the tests compare both paths bit
 * for bit.
 *
 * Layouts (battles first, all contiguous; bool as one byte, 0 or 1): see observe.py.
 */
#include <math.h>
#include <stdint.h>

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
        float alive_f[U], feat[U][OTHER];
        for (int j = 0; j < U; j++) {
            alive_f[j] = alive[j] ? 1.0f : 0.0f;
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
            const float kn = known[k] ? 1.0f : 0.0f;
            float *r = fu + k * FU;
            r[0] = 1.0f * kn;
            r[1] = (fpos[2 * k] * s) * kn;
            r[2] = (fpos[2 * k + 1] * s) * kn;
            r[3] = (on[k] && !dead[k] ? 1.0f : 0.0f) * kn;
            r[4] = ((float)launched[k] * p->inv_salvo) * kn;
            r[5] = (dead[k] ? 1.0f : 0.0f) * kn;
        }

        float *o = obs + b * U * OBS;
        float *g = gstate + b * STATE;
        for (int i = 0; i < U; i++, o += OBS) {
            const float a = alive_f[i];
            float arm = 0.0f, atg = 0.0f;
            if (i >= ND) {
                arm = (float)in->arm[b * NA + i - ND] * p->inv_arm;
                atg = (float)in->atg[b * NA + i - ND] * p->inv_atg;
            }
            o[0] = feat[i][1] * a;
            o[1] = feat[i][2] * a;
            o[2] = feat[i][3] * a;
            o[3] = feat[i][4] * a;
            o[4] = feat[i][5] * a;
            o[5] = arm * a;
            o[6] = atg * a;
            o[7] = 1.0f * a;
            o[8] = step_frac * a;
            for (int c = 0; c < 6; c++) o[9 + c] = strategic[c] * a;
            for (int c = 0; c < USTATE; c++) g[i * USTATE + c] = o[c];

            const float xi = pos[2 * i], yi = pos[2 * i + 1], range = in->uav_range[i];
            float *slot = o + OWN;
            for (int j = 0; j < U; j++) {
                if (j == i) continue;
                const float dx = xi - pos[2 * j], dy = yi - pos[2 * j + 1];
                const float d = sqrtf(dx * dx + dy * dy);
                const float vis = ((d <= range) ? 1.0f : 0.0f) * alive_f[j] * a;
                for (int c = 0; c < OTHER; c++) slot[c] = feat[j][c] * vis;
                slot += OTHER;
            }
            for (int c = 0; c < F * FU; c++) slot[c] = fu[c] * a;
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
