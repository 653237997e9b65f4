/*
 * nlpplan embedded planner: the C API of nlpplan_planner.h around the CasADi-generated
 * functions of nlpplan_generated.c (nlpplan @VERSION@). Work arrays live on the heap: the
 * solver needs megabytes at N = 1000, more than a thread's stack may hold.
 */
#include "nlpplan_planner.h"
#include "nlpplan_generated.h"

#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

/* Layout of the parameter vector p (nlpplan.problem.ParamLayout). */
#define P_X @P_X@
#define P_L0 @P_L0@
#define P_START @P_START@
#define P_GOAL @P_GOAL@
#define P_INTEREST @P_INTEREST@
#define P_ALPHA @P_ALPHA@
#define P_BETA @P_BETA@
#define P_Q @P_Q@
#define P_OFFSET @P_OFFSET@
#define P_SHARPNESS @P_SHARPNESS@
#define P_SIGMA @P_SIGMA@
#define P_GAMMA @P_GAMMA@
#define P_RHO @P_RHO@
#define P_N_EFF @P_N_EFF@
/* The pose-aware layout's pose prior sigmas (MarginalParamLayout; -1: not in p). */
#define P_ROTATION_SIGMA @P_ROTATION_SIGMA@
#define P_POSITION_SIGMA @P_POSITION_SIGMA@
#define N_PARAM @N_PARAM@ /* the problem's parameters p */
/* The learned visibility model's parameters (ParamLayout "vis", 7 per point, and the two
 * globals; -1: not in p). */
#define P_VIS @P_VIS@
#define P_FAR_COEF @P_FAR_COEF@
#define P_AXIS_COEF @P_AXIS_COEF@
#define P_SCALE @P_SCALE@ /* the cost scale, after p in the solver's parameter */
#define N_SOLVER_PARAM @N_SOLVER_PARAM@
/* The end cameras' rotations in p (vec of the 3x3, column-major), the turning cost */
#define P_START_ROTATION @P_START_ROTATION@
#define P_GOAL_ROTATION @P_GOAL_ROTATION@
#define TURN_UB @TURN_UB@ /* 4 sin^2(max_turn / 2): the max_turn rows' upper bound */
#define YAW_MODE @YAW_MODE@ /* yaw or yaw-pitch: a given goal rotation has zero roll */
#define PITCH_LO @PITCH_LO@ /* and a pitch in [PITCH_LO, PITCH_HI] [rad] */
#define PITCH_HI @PITCH_HI@
#define ROTATION_ATOL @ROTATION_ATOL@ /* nlpplan.problem.base.ROTATION_ATOL */

static const double UP[3] = {@UP_X@, @UP_Y@, @UP_Z@};
/* A hard obstacle constraint is violated beyond this [unit] (model.constraints.HARD_TOL). */
#define HARD_TOL @HARD_TOL@

enum { F_SOLVE, F_COST, F_BOUNDS, F_KKT, F_WEIGHTS, F_HARD, F_INITIAL, F_ROTATIONS,
       F_LOOK_AT, N_FUNCTIONS };

typedef int (*generated_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                            casadi_real *w, int mem);
typedef int (*work_fn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                       casadi_int *sz_w);

static const struct {
    generated_fn eval;
    work_fn work;
    void (*incref)(void);
    void (*decref)(void);
    int (*checkout)(void);
    void (*release)(int);
} FUNCTIONS[N_FUNCTIONS] = {
    {nlpplan_solve, nlpplan_solve_work, nlpplan_solve_incref, nlpplan_solve_decref,
     nlpplan_solve_checkout, nlpplan_solve_release},
    {nlpplan_cost, nlpplan_cost_work, nlpplan_cost_incref, nlpplan_cost_decref,
     nlpplan_cost_checkout, nlpplan_cost_release},
    {nlpplan_bounds, nlpplan_bounds_work, nlpplan_bounds_incref, nlpplan_bounds_decref,
     nlpplan_bounds_checkout, nlpplan_bounds_release},
    {nlpplan_kkt, nlpplan_kkt_work, nlpplan_kkt_incref, nlpplan_kkt_decref,
     nlpplan_kkt_checkout, nlpplan_kkt_release},
    {nlpplan_weights, nlpplan_weights_work, nlpplan_weights_incref, nlpplan_weights_decref,
     nlpplan_weights_checkout, nlpplan_weights_release},
    {nlpplan_hard_cost, nlpplan_hard_cost_work, nlpplan_hard_cost_incref,
     nlpplan_hard_cost_decref, nlpplan_hard_cost_checkout, nlpplan_hard_cost_release},
    {nlpplan_initial, nlpplan_initial_work, nlpplan_initial_incref, nlpplan_initial_decref,
     nlpplan_initial_checkout, nlpplan_initial_release},
    {nlpplan_rotations, nlpplan_rotations_work, nlpplan_rotations_incref,
     nlpplan_rotations_decref, nlpplan_rotations_checkout, nlpplan_rotations_release},
    {nlpplan_look_at, nlpplan_look_at_work, nlpplan_look_at_incref, nlpplan_look_at_decref,
     nlpplan_look_at_checkout, nlpplan_look_at_release},
};

struct nlpplan_workspace {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    int mem[N_FUNCTIONS];
    int held; /* functions referenced and checked out so far */
    double p[N_SOLVER_PARAM];
    double w0[3 * NLPPLAN_N_FREE]; /* initial waypoints */
    /* the variables [waypoints; orientation], their bounds and multipliers */
    double x0[NLPPLAN_N_VARIABLES], x[NLPPLAN_N_VARIABLES];
    double lbx[NLPPLAN_N_VARIABLES], ubx[NLPPLAN_N_VARIABLES], lam_x[NLPPLAN_N_VARIABLES];
    double lbg[NLPPLAN_N_CONSTRAINTS + 1], ubg[NLPPLAN_N_CONSTRAINTS + 1];
    double lam_g[NLPPLAN_N_CONSTRAINTS + 1];
    /* the continuation: a stage's start, the kept stage's variables and multipliers */
    double xs[NLPPLAN_N_VARIABLES], bx[NLPPLAN_N_VARIABLES], blam_x[NLPPLAN_N_VARIABLES];
    double blam_g[NLPPLAN_N_CONSTRAINTS + 1];
    double mask[NLPPLAN_N_POINTS]; /* the caller's point weights (or all 1) */
    double look_at[2][9]; /* the start's and the goal's look-at rotations (row-major) */
};

void nlpplan_workspace_free(nlpplan_workspace *ws) {
    int i;
    if (!ws) return;
    for (i = ws->held - 1; i >= 0; --i) {
        FUNCTIONS[i].release(ws->mem[i]);
        FUNCTIONS[i].decref();
    }
    free(ws->arg);
    free(ws->res);
    free(ws->iw);
    free(ws->w);
    free(ws);
}

nlpplan_workspace *nlpplan_workspace_new(void) {
    casadi_int n_arg = 0, n_res = 0, n_iw = 0, n_w = 0;
    int i;
    nlpplan_workspace *ws = (nlpplan_workspace *)calloc(1, sizeof(nlpplan_workspace));
    if (!ws) return NULL;
    for (i = 0; i < N_FUNCTIONS; ++i) {
        casadi_int a, r, iw, w;
        FUNCTIONS[i].incref();
        ws->mem[i] = FUNCTIONS[i].checkout();
        if (ws->mem[i] < 0) {
            FUNCTIONS[i].decref();
            nlpplan_workspace_free(ws);
            return NULL;
        }
        ws->held = i + 1;
        if (FUNCTIONS[i].work(&a, &r, &iw, &w)) {
            nlpplan_workspace_free(ws);
            return NULL;
        }
        if (a > n_arg) n_arg = a;
        if (r > n_res) n_res = r;
        if (iw > n_iw) n_iw = iw;
        if (w > n_w) n_w = w;
    }
    /* +1: malloc(0) may return NULL */
    ws->arg = (const casadi_real **)calloc((size_t)n_arg + 1, sizeof(casadi_real *));
    ws->res = (casadi_real **)calloc((size_t)n_res + 1, sizeof(casadi_real *));
    ws->iw = (casadi_int *)malloc(((size_t)n_iw + 1) * sizeof(casadi_int));
    ws->w = (casadi_real *)malloc(((size_t)n_w + 1) * sizeof(casadi_real));
    if (!ws->arg || !ws->res || !ws->iw || !ws->w) {
        nlpplan_workspace_free(ws);
        return NULL;
    }
    return ws;
}

const char *nlpplan_status_string(int status) {
    switch (status) {
    case NLPPLAN_CONVERGED: return "converged";
    case NLPPLAN_NOT_CONVERGED: return "not converged";
    case NLPPLAN_SOLVER_ERROR: return "solver error";
    case NLPPLAN_NONFINITE: return "non-finite result";
    case NLPPLAN_BAD_INPUT: return "bad input";
    case NLPPLAN_NO_MEMORY: return "no workspace";
    case NLPPLAN_INFEASIBLE: return "breaks a hard constraint";
    default: return "unknown status";
    }
}

/* Evaluate generated function `f` with the given inputs and outputs (NULL: unused). */
static int call(nlpplan_workspace *ws, int f, const double **in, int n_in, double **out,
                int n_out) {
    int i;
    for (i = 0; i < n_in; ++i) ws->arg[i] = in[i];
    for (i = 0; i < n_out; ++i) ws->res[i] = out[i];
    return FUNCTIONS[f].eval(ws->arg, ws->res, ws->iw, ws->w, ws->mem[f]);
}

static int all_finite(const double *v, size_t n) {
    size_t i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* Positive definite by Sylvester's criterion on the SYM3 entries a11 a12 a13 a22 a23 a33. */
static int positive_definite(const double *a) {
    double m2 = a[0] * a[3] - a[1] * a[1];
    double det = a[0] * (a[3] * a[5] - a[4] * a[4]) - a[1] * (a[1] * a[5] - a[4] * a[2]) +
                 a[2] * (a[1] * a[4] - a[3] * a[2]);
    return a[0] > 0 && m2 > 0 && det > 0;
}

/* The look-at pose of a camera at p is undefined at the interest point c or along up
 * (the thresholds of nlpplan.camera.check_pose). */
static int pose_ok(const double *p, const double *c) {
    double d[3], cr[3], dist, nc = 0, nu = 0;
    int i;
    for (i = 0; i < 3; ++i) {
        d[i] = c[i] - p[i];
        nc += c[i] * c[i];
        nu += UP[i] * UP[i];
    }
    dist = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    if (dist <= 1e-9 * fmax(1.0, sqrt(nc))) return 0;
    cr[0] = d[1] * UP[2] - d[2] * UP[1];
    cr[1] = d[2] * UP[0] - d[0] * UP[2];
    cr[2] = d[0] * UP[1] - d[1] * UP[0];
    return sqrt(cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]) / (dist * sqrt(nu)) >= 1e-6;
}

/* ---- start and goal rotations (turning cost, path.goal_orientation: given) ---- */
/* A rotation: finite, |R R^T - I| <= ROTATION_ATOL entrywise, det > 0 (row-major). */
static int is_rotation(const double *R) {
    int i, j, k;
    double det;
    if (!all_finite(R, 9)) return 0;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            double d = 0;
            for (k = 0; k < 3; ++k) d += R[3 * i + k] * R[3 * j + k];
            if (fabs(d - (i == j)) > ROTATION_ATOL) return 0;
        }
    det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) +
          R[2] * (R[3] * R[7] - R[4] * R[6]);
    return det > 0;
}

/* In the yaw modes the goal camera takes zero roll (x_c horizontal, image y down) and a
 * pitch asin(z_c . up) within the limits (nlpplan.problem.base.check_goal_rotation). */
static int yaw_goal_ok(const double *R) {
    double nu = sqrt(UP[0] * UP[0] + UP[1] * UP[1] + UP[2] * UP[2]), xu = 0, yu = 0, zu = 0;
    double pitch;
    int i;
    for (i = 0; i < 3; ++i) {
        xu += R[i] * UP[i] / nu;
        yu += R[3 + i] * UP[i] / nu;
        zu += R[6 + i] * UP[i] / nu;
    }
    pitch = asin(fmax(-1.0, fmin(1.0, zu)));
    return fabs(xu / cos(pitch)) <= ROTATION_ATOL && yu < 0 &&
           pitch >= PITCH_LO - ROTATION_ATOL && pitch <= PITCH_HI + ROTATION_ATOL;
}

static int check_rotations(const nlpplan_input *in) {
    if (!isfinite(in->gamma) || !(in->gamma >= 0)) return 0;
    if (in->start_rotation && !is_rotation(in->start_rotation)) return 0;
    if (NLPPLAN_GOAL_GIVEN) {
        if (!in->goal_rotation || !is_rotation(in->goal_rotation)) return 0;
        if (YAW_MODE && !yaw_goal_ok(in->goal_rotation)) return 0;
    }
    return 1;
}

/* p's rotation at `at` (column-major) from the row-major R. */
static void put_rotation(double *p, int at, const double *R) {
    int i, j;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) p[at + 3 * j + i] = R[3 * i + j];
}
/* ---- end of the start and goal rotations ---- */

static int check_input(const nlpplan_input *in) {
    double scalars[6];
    int i;
    if (!in->points || !in->prior) return 0;
    scalars[0] = in->alpha;
    scalars[1] = in->beta;
    scalars[2] = in->q;
    scalars[3] = in->offset;
    scalars[4] = in->sharpness;
    scalars[5] = in->sigma;
    if (!all_finite(in->points, 3 * (size_t)NLPPLAN_N_POINTS) ||
        !all_finite(in->prior, 6 * (size_t)NLPPLAN_N_POINTS) || !all_finite(in->start, 3) ||
        !all_finite(in->goal, 3) || !all_finite(in->interest, 3) || !all_finite(scalars, 6))
        return 0;
    if (!(in->alpha > 0) || !(in->q >= 1) || !(in->offset >= 0) || !(in->sigma > 0) ||
        !(in->sharpness > 0) || !(in->beta >= 0))
        return 0;
    if (in->initial && !all_finite(in->initial, 3 * (size_t)NLPPLAN_N_FREE)) return 0;
    if (in->bound_kind < NLPPLAN_BOUND_NONE || in->bound_kind > NLPPLAN_BOUND_GIVEN) return 0;
    if (in->bound_kind == NLPPLAN_BOUND_GIVEN && !(in->bound > 0)) return 0;
    if (!(in->n_effective >= 0) || !isfinite(in->n_effective)) return 0;
    if (in->weights) {
        if (!all_finite(in->weights, (size_t)NLPPLAN_N_POINTS)) return 0;
        for (i = 0; i < NLPPLAN_N_POINTS; ++i)
            if (!(in->weights[i] >= 0)) return 0;
    }
    for (i = 0; i < NLPPLAN_N_POINTS; ++i)
        if (!positive_definite(in->prior + 6 * i)) return 0;
    if (!check_rotations(in)) return 0;
    return pose_ok(in->start, in->interest) && pose_ok(in->goal, in->interest);
}

/* Pose-aware export: the future poses' prior sigmas into p (finite, > 0); the marginal U
 * weighs every point 1/N, so point weights must be NULL or all 1 and n_effective 0 or N.
 * Returns 0 on bad input; nothing to do in a known-pose export. */
static int set_pose_prior(const nlpplan_input *in, double *p) {
#if NLPPLAN_POSE_AWARE
    int i;
    if (!(isfinite(in->rotation_sigma) && in->rotation_sigma > 0 &&
          isfinite(in->position_sigma) && in->position_sigma > 0))
        return 0;
    if (in->weights)
        for (i = 0; i < NLPPLAN_N_POINTS; ++i)
            if (in->weights[i] != 1.0) return 0;
    if (!(in->n_effective == 0 || in->n_effective == (double)NLPPLAN_N_POINTS)) return 0;
    p[P_ROTATION_SIGMA] = in->rotation_sigma;
    p[P_POSITION_SIGMA] = in->position_sigma;
#else
    (void)in;
    (void)p;
#endif
    return 1;
}

/* The never-worse guard (nlpplan.planner.guard's rules). A candidate is valid when its
 * variables and hard cost are finite, its rotations are rotations and no camera is
 * farther than FAR_FACTOR times the scene's size from the start (nlpplan_hard_cost's
 * `invalid`: 0 valid, 1 a rotation that is none, 2 far; 3 here: not finite); its
 * excess[k] is how much it breaks the guard group k (0: kept). */
static int guard_feasible(const double *excess) {
    int k;
    for (k = 0; k < NLPPLAN_N_GUARD; ++k)
        if (excess[k] > 0) return 0;
    return 1;
}

/* Whether candidate a is strictly better than b: valid beats invalid, feasible beats
 * infeasible, then the least hard cost; among infeasible ones a must break no group more
 * and some less (or all equally at a lower cost). */
static int guard_better(int inv_a, double c_a, const double *ex_a, int inv_b, double c_b,
                        const double *ex_b) {
    int k, less = 0;
    if ((inv_a != 0) != (inv_b != 0)) return inv_a == 0;
    if (inv_a) return 0;
    if (guard_feasible(ex_a) != guard_feasible(ex_b)) return guard_feasible(ex_a);
    if (guard_feasible(ex_a)) return c_a < c_b;
    for (k = 0; k < NLPPLAN_N_GUARD; ++k) {
        if (ex_a[k] > ex_b[k]) return 0;
        if (ex_a[k] < ex_b[k]) less = 1;
    }
    return less || c_a < c_b;
}

static int guard_assess(nlpplan_workspace *ws, const double *x, const double *p, double L,
                        double *cost, double *excess, int *invalid) {
    const double *args[3];
    double *outs[3], code = 0.0;
    int k;
    args[0] = x;
    args[1] = p;
    args[2] = &L;
    outs[0] = cost;
    outs[1] = excess;
    outs[2] = &code;
    if (call(ws, F_HARD, args, 3, outs, 3)) return 1;
    *invalid = (int)code;
    if (!all_finite(x, (size_t)NLPPLAN_N_VARIABLES) || !isfinite(*cost)) *invalid = 3;
    if (*invalid) {
        *cost = INFINITY;
        for (k = 0; k < NLPPLAN_N_GUARD; ++k) excess[k] = 0.0;
    }
    return 0;
}

/* Assess the initial path (ws->x0) and the solver's (ws->x); *chosen is the better (the
 * initial path unless the solver's is strictly better); fills out's guard fields. */
static int guard(nlpplan_workspace *ws, const double *p, double L, nlpplan_output *out,
                 const double **chosen) {
    int inv0, inv;
    double plan_excess[NLPPLAN_N_GUARD], plan_cost;
    if (guard_assess(ws, ws->x0, p, L, &out->start_hard_cost, out->start_excess, &inv0) ||
        guard_assess(ws, ws->x, p, L, &plan_cost, plan_excess, &inv))
        return 1;
    out->invalid = inv;
    out->improved = guard_better(inv, plan_cost, plan_excess, inv0, out->start_hard_cost,
                                 out->start_excess);
    out->returned_initial = !out->improved;
    *chosen = out->improved ? ws->x : ws->x0;
    out->hard_cost = out->improved ? plan_cost : out->start_hard_cost;
    memcpy(out->excess, out->improved ? plan_excess : out->start_excess,
           sizeof(out->excess));
    if (out->improved)
        out->reason = guard_feasible(plan_excess)
            ? "the solver's path is better under the hard visibility test"
            : "the solver's path breaks the hard constraints less than the initial path";
    else if (inv == 3)
        out->reason = "the solver's path is not finite: the initial path is returned";
    else if (inv == 2)
        out->reason = "a camera of the solver's path is farther than FAR_FACTOR times the "
                      "scene's size from the start: the initial path is returned";
    else if (inv == 1)
        out->reason = "a camera rotation of the solver's path is none (a camera on the "
                      "interest point): the initial path is returned";
    else if (!guard_feasible(plan_excess))
        out->reason = "the solver's path breaks a hard constraint no less than the initial "
                      "path: the initial path is returned";
    else if (plan_cost == out->start_hard_cost)
        out->reason = "the solver's path costs the same as the initial path under the hard "
                      "visibility test: the initial path is returned";
    else
        out->reason = "the solver's path is worse under the hard visibility test: the "
                      "initial path is returned";
    return 0;
}

const char *nlpplan_guard_label(int k) {
    static const char *const LABELS[NLPPLAN_N_GUARD] = {@GUARD_LABELS@};
    return k >= 0 && k < NLPPLAN_N_GUARD ? LABELS[k] : "";
}

/* Learned visibility: the points' parameters and the two globals into p (finite, each
 * mean observing direction a unit vector to 1e-6, as model.visibility_model.check_params).
 * Returns 0 on bad input; nothing to do with the field-of-view model. */
static int set_visibility(const nlpplan_input *in, double *p) {
#if NLPPLAN_LEARNED
    int i;
    const double *v = in->visibility_params;
    if (!v || !all_finite(v, 7 * (size_t)NLPPLAN_N_POINTS) ||
        !all_finite(in->visibility_globals, 2))
        return 0;
    for (i = 0; i < NLPPLAN_N_POINTS; ++i) {
        const double *n = v + 7 * i;
        if (!(fabs(sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) - 1.0) <= 1e-6)) return 0;
    }
    memcpy(p + P_VIS, v, 7 * (size_t)NLPPLAN_N_POINTS * sizeof(double));
    p[P_FAR_COEF] = in->visibility_globals[0];
    p[P_AXIS_COEF] = in->visibility_globals[1];
#else
    (void)in;
    (void)p;
#endif
    return 1;
}

/* One SQP solve from `start` (not ws->x) with ws->p: cost scale 1 / C(start), as the
 * Python solvers (U ~ 1e-4 makes absolute tolerances meaningless otherwise), cold
 * multipliers; the solution into ws->x, ws->lam_x, ws->lam_g. Nonzero: an error. */
static int solve_stage(nlpplan_workspace *ws, const double *start) {
    const double *args[8];
    double *outs[6], c0, f;
    args[0] = start;
    args[1] = ws->p;
    outs[0] = &c0;
    outs[1] = outs[2] = outs[3] = NULL;
    if (call(ws, F_COST, args, 2, outs, 4)) return 1;
    ws->p[P_SCALE] = isfinite(c0) && c0 > 0 ? 1.0 / c0 : 1.0;
    /* inputs x0 p lbx ubx lbg ubg lam_x0 lam_g0, outputs x f g lam_x lam_g lam_p (NULL
     * bounds: -inf / +inf; NULL multipliers: 0) */
    args[0] = start;
    args[1] = ws->p;
    args[2] = ws->lbx;
    args[3] = ws->ubx;
    args[4] = ws->lbg;
    args[5] = ws->ubg;
    args[6] = args[7] = NULL;
    outs[0] = ws->x;
    outs[1] = &f;
    outs[2] = outs[5] = NULL;
    outs[3] = ws->lam_x;
    outs[4] = ws->lam_g;
    return call(ws, F_SOLVE, args, 8, outs, 6);
}

/* The relative smooth-vs-hard gap of ws->x at ws->p's sharpness (stage_gap of
 * nlpplan.solvers.continuation) and its hard cost. */
static int stage_gap(nlpplan_workspace *ws, double L, double *hard, double *gap) {
    const double *args[3];
    double *outs[4], smooth, excess[NLPPLAN_N_GUARD + 1], code;
    args[0] = ws->x;
    args[1] = ws->p;
    args[2] = &L;
    outs[0] = &smooth;
    outs[1] = outs[2] = outs[3] = NULL;
    if (call(ws, F_COST, args, 2, outs, 4)) return 1;
    outs[0] = hard;
    outs[1] = excess;
    outs[2] = &code;
    if (call(ws, F_HARD, args, 3, outs, 3)) return 1;
    *gap = fabs(smooth - *hard) / *hard;
    return 0;
}

/* The sharpness continuation of nlpplan.planner.refine.sharpen from the stage-0 plan in
 * ws->x: re-solve from the last stage, NLPPLAN_CONTINUATION_FACTOR times sharper, while its
 * gap exceeds NLPPLAN_GAP_TOL (at most NLPPLAN_CONTINUATION_STAGES times); leaves the kept
 * stage (the first of least hard cost within NLPPLAN_GAP_TOL, else the last) in ws->x and
 * its multipliers, sharpness and scale in ws and ws->p. */
static int continuation(nlpplan_workspace *ws, double L, nlpplan_output *out) {
#if NLPPLAN_CONTINUATION
    double *p = ws->p, hard, gap, best = INFINITY, best_s = 0, best_scale = 0;
    int k, kept = 0;
    for (k = 0;; ++k) {
        if (stage_gap(ws, L, &hard, &gap)) return 1;
        if (gap <= NLPPLAN_GAP_TOL && (!kept || hard < best)) {
            kept = 1;
            best = hard;
            best_s = p[P_SHARPNESS];
            best_scale = p[P_SCALE];
            memcpy(ws->bx, ws->x, sizeof(ws->x));
            memcpy(ws->blam_x, ws->lam_x, sizeof(ws->lam_x));
            memcpy(ws->blam_g, ws->lam_g, sizeof(ws->lam_g));
        }
        if (gap <= NLPPLAN_GAP_TOL || k == NLPPLAN_CONTINUATION_STAGES) break;
        memcpy(ws->xs, ws->x, sizeof(ws->x));
        p[P_SHARPNESS] *= NLPPLAN_CONTINUATION_FACTOR;
        if (solve_stage(ws, ws->xs)) return 1;
        out->stages += 1;
    }
    if (kept) {
        memcpy(ws->x, ws->bx, sizeof(ws->x));
        memcpy(ws->lam_x, ws->blam_x, sizeof(ws->lam_x));
        memcpy(ws->lam_g, ws->blam_g, sizeof(ws->lam_g));
        p[P_SHARPNESS] = best_s;
        p[P_SCALE] = best_scale;
    }
    out->sharpness = p[P_SHARPNESS];
#else
    (void)ws;
    (void)L;
    (void)out;
#endif
    return 0;
}

int nlpplan_plan(const nlpplan_input *in, nlpplan_output *out, nlpplan_workspace *ws) {
    double *p, s0, L, bounds[3], terms[4], kkt[2];
    const double *args[8], *chosen;
    double *outs[6];
    int k, flag;
    if (!out) return NLPPLAN_BAD_INPUT;
    memset(out, 0, sizeof(*out));
    out->status = NLPPLAN_NO_MEMORY;
    if (!ws) return out->status;
    out->status = NLPPLAN_BAD_INPUT;
    if (!in || !check_input(in)) return out->status;

    /* Parameter vector, as nlpplan.problem.ParamLayout.pack. */
    p = ws->p;
    memcpy(p + P_X, in->points, 3 * (size_t)NLPPLAN_N_POINTS * sizeof(double));
    memcpy(p + P_L0, in->prior, 6 * (size_t)NLPPLAN_N_POINTS * sizeof(double));
    memcpy(p + P_START, in->start, 3 * sizeof(double));
    memcpy(p + P_GOAL, in->goal, 3 * sizeof(double));
    memcpy(p + P_INTEREST, in->interest, 3 * sizeof(double));
    p[P_ALPHA] = in->alpha;
    p[P_BETA] = in->beta;
    p[P_Q] = in->q;
    p[P_OFFSET] = in->offset;
    p[P_SHARPNESS] = in->sharpness;
    p[P_SIGMA] = in->sigma;
    if (!set_pose_prior(in, p)) return out->status; /* BAD_INPUT */
    if (!set_visibility(in, p)) return out->status; /* BAD_INPUT */
    /* The turning weight and the end cameras' rotations (given, or the look-at ones). */
    p[P_GAMMA] = in->gamma;
    args[0] = p;
    outs[0] = ws->look_at[0];
    outs[1] = ws->look_at[1];
    if (call(ws, F_LOOK_AT, args, 1, outs, 2)) return out->status = NLPPLAN_SOLVER_ERROR;
    put_rotation(p, P_START_ROTATION, in->start_rotation ? in->start_rotation : ws->look_at[0]);
    put_rotation(p, P_GOAL_ROTATION,
                 NLPPLAN_GOAL_GIVEN ? in->goal_rotation : ws->look_at[1]);
    /* Criterion weights rho of the prior and the point weights (nlpplan_weights). */
    for (k = 0; k < NLPPLAN_N_POINTS; ++k) ws->mask[k] = in->weights ? in->weights[k] : 1.0;
    args[0] = in->prior;
    args[1] = ws->mask;
    outs[0] = p + P_RHO;
    if (call(ws, F_WEIGHTS, args, 2, outs, 1)) return out->status = NLPPLAN_SOLVER_ERROR;
    p[P_N_EFF] = in->n_effective > 0 ? in->n_effective : (double)NLPPLAN_N_POINTS;

    /* Initial free waypoints: given, or equally spaced on the straight line. */
    for (k = 0; k < NLPPLAN_N_FREE; ++k) {
        int a;
        double t = (double)(k + 1) / (double)(NLPPLAN_N_FREE + 1);
        for (a = 0; a < 3; ++a)
            ws->w0[3 * k + a] = in->initial ? in->initial[3 * k + a]
                                            : in->start[a] + t * (in->goal[a] - in->start[a]);
    }
    /* The variables: the waypoints and, with orientation variables, the look-at cameras'
     * (nlpplan_initial; also the variable bounds, the pitch limits). */
    args[0] = ws->w0;
    args[1] = p;
    outs[0] = ws->x0;
    outs[1] = ws->lbx;
    outs[2] = ws->ubx;
    if (call(ws, F_INITIAL, args, 2, outs, 3)) return out->status = NLPPLAN_SOLVER_ERROR;

    /* Ellipsoid bound, as nlpplan.planner.Planner.bounds: none when the straight path
     * violates a hard obstacle constraint (then no bound from it is valid). */
    L = INFINITY;
    if (in->bound_kind == NLPPLAN_BOUND_GIVEN) {
        L = in->bound;
    } else if (in->bound_kind != NLPPLAN_BOUND_NONE) {
        args[0] = p;
        outs[0] = &bounds[0];
        outs[1] = &bounds[1];
        outs[2] = &bounds[2];
        if (call(ws, F_BOUNDS, args, 1, outs, 3)) return out->status = NLPPLAN_SOLVER_ERROR;
        L = in->bound_kind == NLPPLAN_BOUND_PAPER ? bounds[0] : bounds[1];
        if (bounds[2] > 0) L = INFINITY;
    }
    for (k = 0; k < NLPPLAN_N_CONSTRAINTS; ++k) {
        ws->lbg[k] = -INFINITY;
        ws->ubg[k] = k < NLPPLAN_N_FREE ? L : 0.0;
        if (k >= NLPPLAN_N_CONSTRAINTS - NLPPLAN_N_TURN) ws->ubg[k] = TURN_UB; /* max_turn */
        ws->lam_g[k] = 0.0;
    }

    /* Solve (and, with NLPPLAN_CONTINUATION, continue in the sharpness). */
    s0 = p[P_SHARPNESS];
    flag = solve_stage(ws, ws->x0);
    out->stages = 1;
    out->sharpness = s0;
    if (!flag) flag = continuation(ws, L, out);
    p[P_SHARPNESS] = s0; /* the guard and the reported cost at the input sharpness */

    for (k = 0; k < 3; ++k) {
        out->path[k] = in->start[k];
        out->path[3 * (NLPPLAN_N_CAMERAS - 1) + k] = in->goal[k];
    }
    memcpy(out->path + 3, ws->x, 3 * (size_t)NLPPLAN_N_FREE * sizeof(double));
    memcpy(out->x, ws->x, (size_t)NLPPLAN_N_VARIABLES * sizeof(double));
    out->bound = L;
    if (flag) return out->status = NLPPLAN_SOLVER_ERROR;

    /* Never worse than the initial path (guard below, the rules of planner.guard). */
    if (guard(ws, p, L, out, &chosen)) return out->status = NLPPLAN_SOLVER_ERROR;
    if (chosen == ws->x0) { /* the initial variables: waypoints and orientation */
        memcpy(out->path + 3, ws->x0, 3 * (size_t)NLPPLAN_N_FREE * sizeof(double));
        memcpy(out->x, ws->x0, (size_t)NLPPLAN_N_VARIABLES * sizeof(double));
    }

    /* The returned plan's rotations and cost (the solver's or, not improved, the initial's). */
    args[0] = chosen;
    args[1] = p;
    outs[0] = out->rotations;
    if (call(ws, F_ROTATIONS, args, 2, outs, 1)) return out->status = NLPPLAN_SOLVER_ERROR;

    args[0] = chosen;
    args[1] = p;
    outs[0] = &terms[0];
    outs[1] = &terms[1];
    outs[2] = &terms[2];
    outs[3] = &terms[3];
    if (call(ws, F_COST, args, 2, outs, 4)) return out->status = NLPPLAN_SOLVER_ERROR;
    out->cost = terms[0];
    out->uncertainty = terms[1];
    out->path_cost = terms[2];
    out->obstacle_cost = terms[3];

    p[P_SHARPNESS] = out->sharpness; /* the KKT values at the kept stage's (and scale) */
    args[0] = ws->x;
    args[1] = p;
    args[2] = ws->lam_g;
    args[3] = ws->ubg;
    args[4] = ws->lam_x;
    outs[0] = &kkt[0];
    outs[1] = &kkt[1];
    if (call(ws, F_KKT, args, 5, outs, 2)) return out->status = NLPPLAN_SOLVER_ERROR;
    p[P_SHARPNESS] = s0;
    out->dual_infeasibility = kkt[0];
    out->primal_infeasibility = kkt[1];

    if (guard_feasible(out->excess) == 0) return out->status = NLPPLAN_INFEASIBLE;
    if (!all_finite(ws->x, (size_t)NLPPLAN_N_VARIABLES) || !all_finite(terms, 4))
        return out->status = NLPPLAN_NONFINITE;
    out->status = kkt[0] < NLPPLAN_TOL && kkt[1] < NLPPLAN_TOL ? NLPPLAN_CONVERGED
                                                               : NLPPLAN_NOT_CONVERGED;
    return out->status;
}
