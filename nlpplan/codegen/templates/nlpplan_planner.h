/*
 * nlpplan embedded view-path planner for scene '@NAME@' (nlpplan @VERSION@, CasADi @CASADI_VERSION@).
 *
 * Plans the free waypoints of a camera path from `start` to `goal` that minimize
 *   C = U + alpha D + beta Phi (+ gamma T with the turning cost, NLPPLAN_TURNING),
 * U = (1/n_eff) sum_i rho_i c_i the uncertainty criterion (here "@CRITERION@": c_i the
 * trace of point i's covariance; rho_i the caller's point weight, divided by the trace of
 * the prior covariance for "relative-a"; see nlpplan.model.criteria), D the path cost, Phi the
 * obstacle potential, inside the ellipsoid bound of Theorem 1, with the SQP method
 * (CasADi sqpmethod + qrqp, Gauss-Newton Hessian) generated to C@SOLVER_NOTE@.
 *
 * Future camera poses: @POSES@. With "estimated" (NLPPLAN_POSE_AWARE 1, cost.poses:
 * estimated) U is the marginal mean trace of the point covariances when the future cameras'
 * poses are estimated with the points, each with an isotropic Gaussian prior of the
 * inputs rotation_sigma [rad] and position_sigma [unit] (nlpplan.model.marginal); the
 * bound, the reported U and the never-worse test use the same marginal U.
 *
 * The shape is fixed at export: exactly NLPPLAN_N_POINTS points and NLPPLAN_N_FREE free
 * waypoints; the camera intrinsics, the up vector, obstacles and the solver options are
 * compiled in. Everything else is an input. Needs only the C library and libm.
 *
 * Usage:
 *   nlpplan_workspace *ws = nlpplan_workspace_new();   (heap; NULL if out of memory)
 *   nlpplan_input in = {...};  nlpplan_output out;
 *   int status = nlpplan_plan(&in, &out, ws);          (re-use ws for every plan)
 *   nlpplan_workspace_free(ws);
 * One workspace at a time per process (the generated code keeps one static memory slot per
 * function; compile with -DCASADI_MAX_NUM_THREADS=n for n concurrent workspaces).
 */
#ifndef NLPPLAN_PLANNER_H
#define NLPPLAN_PLANNER_H

#ifdef __cplusplus
extern "C" {
#endif

#define NLPPLAN_N_POINTS @N_POINTS@            /* N, points of the structure */
#define NLPPLAN_N_FREE @N_FREE@                /* K, free waypoints */
#define NLPPLAN_N_CAMERAS (NLPPLAN_N_FREE + 2) /* M, cameras on the path */
#define NLPPLAN_N_THETA @N_THETA@              /* orientation variables [rad] */
#define NLPPLAN_N_VARIABLES @N_VARIABLES@      /* 3K waypoint entries, then N_THETA */
#define NLPPLAN_ORIENTATION "@ORIENTATION@"    /* camera.orientation (compiled in) */
#define NLPPLAN_N_CONSTRAINTS @N_CONSTRAINTS@  /* K ellipsoid sums, then hard obstacles,
                                                 then NLPPLAN_N_TURN max_turn rows */
#define NLPPLAN_MAX_ITER @MAX_ITER@            /* SQP iterations at most (compiled in) */
#define NLPPLAN_TOL @TOL@                      /* tolerance on both infeasibilities */
#define NLPPLAN_CRITERION "@CRITERION@"        /* cost.criterion (compiled in) */
#define NLPPLAN_POSE_AWARE @POSE_AWARE@          /* 1: future poses estimated (marginal U) */
#define NLPPLAN_POSES "@POSES@"                /* cost.poses (compiled in) */
#define NLPPLAN_LEARNED @LEARNED@              /* 1: the learned visibility model */
#define NLPPLAN_VISIBILITY_MODEL "@VISIBILITY_MODEL@" /* visibility.model (compiled in) */
/* The sharpness continuation (visibility.continuation; the Python planner's schedule):
 * while the plan's relative smooth-vs-hard cost gap |C_smooth - C_hard| / C_hard exceeds
 * NLPPLAN_GAP_TOL, re-solve from it at NLPPLAN_CONTINUATION_FACTOR times the sharpness, at
 * most NLPPLAN_CONTINUATION_STAGES times; the stage of least hard cost among those within
 * NLPPLAN_GAP_TOL is kept (none within: the last), then the never-worse guard. 0: one solve
 * at nlpplan_input.sharpness. */
#define NLPPLAN_CONTINUATION @CONTINUATION@
#define NLPPLAN_CONTINUATION_STAGES @CONTINUATION_STAGES@
#define NLPPLAN_CONTINUATION_FACTOR @CONTINUATION_FACTOR@
#define NLPPLAN_GAP_TOL @GAP_TOL@

/* Turning cost and the end cameras' rotations (compiled in). T = (M-1) sum_j
 * (3 - tr(R_{j+1}^T R_j)) over the M cameras, the first the start camera's rotation
 * (nlpplan_input.start_rotation); the goal camera's is nlpplan_input.goal_rotation when
 * NLPPLAN_GOAL_GIVEN. */
#define NLPPLAN_TURNING @TURNING@              /* 1: the graph has gamma T (cost.gamma) */
#define NLPPLAN_N_GUARD @N_GUARD@              /* hard constraint groups the guard checks
                                                  (nlpplan_guard_label) */
#define NLPPLAN_N_TURN @N_TURN@                /* max_turn constraints (camera.max_turn) */
#define NLPPLAN_GOAL_ORIENTATION "@GOAL_ORIENTATION@" /* path.goal_orientation */
#define NLPPLAN_GOAL_GIVEN @GOAL_GIVEN@        /* 1: goal_rotation is the goal camera's */

/* Ellipsoid bound |w - start| + |w - goal| <= L on every free waypoint w. */
enum nlpplan_bound_kind {
    NLPPLAN_BOUND_NONE = 0,  /* no bound */
    NLPPLAN_BOUND_PAPER = 1, /* the paper's L, from the straight path */
    NLPPLAN_BOUND_TIGHT = 2, /* the Hoelder L, from the straight path (never larger) */
    NLPPLAN_BOUND_GIVEN = 3  /* nlpplan_input.bound */
};

/* What nlpplan_plan returns (and stores in nlpplan_output.status). The generated SQP
 * reports no status of its own; it is recovered from the solution: CONVERGED when the dual
 * and primal infeasibilities (inf-norms, the tests sqpmethod stops on) are both below
 * NLPPLAN_TOL, else NOT_CONVERGED (stopped at NLPPLAN_MAX_ITER or on a step below 1e-10;
 * the path is the last iterate). */
enum nlpplan_status {
    NLPPLAN_CONVERGED = 0,
    NLPPLAN_NOT_CONVERGED = 1, /* a path is returned, but not a verified local optimum */
    NLPPLAN_SOLVER_ERROR = 2,  /* the generated solver returned an error flag */
    NLPPLAN_NONFINITE = 3,     /* the solution or its cost is NaN or infinite */
    NLPPLAN_BAD_INPUT = 4,     /* NULL or non-finite input, prior not positive definite,
                                  negative weight, n_effective < 0, camera at the interest
                                  point or looking along up, gamma < 0, a start or goal
                                  rotation that is none (or, in the yaw modes, a goal
                                  rotation the camera cannot take), no goal rotation
                                  with NLPPLAN_GOAL_GIVEN; pose-aware: a pose sigma not
                                  > 0, a weight other than 1, n_effective not 0 or N;
                                  learned: visibility_params NULL, not finite or with a
                                  direction not a unit vector, globals not finite */
    NLPPLAN_NO_MEMORY = 5,     /* workspace missing */
    NLPPLAN_INFEASIBLE = 6     /* the returned path breaks a hard constraint (out filled;
                                  see excess): no path found keeps it, and the initial
                                  path breaks it too (else the initial path is returned) */
};

/* Inputs of one plan. Units are the scene's (e.g. metres), pixels for the image. */
typedef struct {
    const double *points;  /* [N*3] structure estimate, x y z per point */
    const double *prior;   /* [N*6] prior information per point, symmetric 3x3 as
                              a11 a12 a13 a22 a23 a33 [1/unit^2]; must be positive definite */
    double start[3];       /* current camera position (its image is in the prior) */
    double goal[3];        /* goal camera position */
    double interest[3];    /* point every camera looks at (e.g. the structure's centroid) */
    double alpha;          /* path weight (> 0) */
    double beta;           /* obstacle weight */
    double q;              /* path exponent (>= 1) */
    double offset;         /* path offset d (>= 0) [unit] */
    double sharpness;      /* visibility sharpness [1/px] */
    double sigma;          /* pixel noise [px] */
    int bound_kind;        /* enum nlpplan_bound_kind */
    double bound;          /* L [unit], used with NLPPLAN_BOUND_GIVEN */
    const double *initial; /* [K*3] initial free waypoints x y z, or NULL: the straight path */
    const double *weights; /* [N] point weights >= 0, or NULL: all 1. A point of weight 0
                              changes nothing (give it any positive definite prior) */
    double n_effective;    /* normalizer n_eff > 0 of U, or 0: N */
    /* The future cameras' pose prior, used when NLPPLAN_POSE_AWARE is 1 (ignored else);
     * then weights must be NULL or all 1 and n_effective 0 or N (the marginal U weighs
     * every point 1/N: its pose term couples all points). */
    double rotation_sigma; /* prior standard deviation of each rotation axis [rad], > 0 */
    double position_sigma; /* prior standard deviation of each centre coordinate [unit], > 0 */
    /* Turning cost and the end cameras' rotations: world-to-camera, row-major 3x3 (rows
     * x_c, y_c, z_c), orthonormal with determinant +1 (to 1e-6). Zero-initialized
     * inputs (gamma 0, NULL) keep the plan without them. */
    double gamma;                 /* turning weight >= 0 (used when NLPPLAN_TURNING) */
    const double *start_rotation; /* [9] the current camera's rotation, or NULL: its
                                     look-at rotation towards `interest` */
    const double *goal_rotation;  /* [9] the goal camera's rotation with NLPPLAN_GOAL_GIVEN
                                     (required then; in the yaw modes of zero roll and a
                                     pitch the camera takes), ignored otherwise */
    /* The learned visibility model, used when NLPPLAN_LEARNED is 1 (ignored else): every
     * view's weight times the point's detection probability p = logistic(z),
     * z = b - a (1 - d.n) - s (l - m)^2 + g (l - m) - h (1 - cos_axis) (d the unit ray point
     * -> camera, l the log distance; nlpplan.model.visibility_model). */
    const double *visibility_params; /* [N*7] per point nx ny nz (n, a unit vector to 1e-6)
                                        b (intercept) a (angle_coef) m (log_dist_mean)
                                        s (scale_coef); required with NLPPLAN_LEARNED */
    double visibility_globals[2];    /* g (far_coef), h (axis_coef) */
} nlpplan_input;

/* Results of one plan. */
typedef struct {
    double path[NLPPLAN_N_CAMERAS * 3]; /* planned path, start to goal, x y z per camera */
    double x[NLPPLAN_N_VARIABLES];      /* the solution: K waypoints x y z, then the
                                           orientation variables [rad] (camera after camera) */
    double rotations[NLPPLAN_N_CAMERAS * 9]; /* world-to-camera rotation of every camera,
                                                start to goal, row-major 3x3 (rows x_c, y_c,
                                                z_c); the start's start_rotation */
    double cost;                        /* C at the path (smooth visibility, as minimized) */
    double uncertainty;                 /* U, the criterion (smooth visibility) */
    double path_cost;                   /* D */
    double obstacle_cost;               /* Phi */
    double bound;                       /* L applied [unit] (INFINITY: none) */
    double dual_infeasibility;          /* |grad of the scaled Lagrangian|_inf */
    double primal_infeasibility;        /* largest constraint violation [unit] */
    double hard_cost;                   /* C at the path, hard visibility test (reported) */
    double start_hard_cost;             /* C at the initial path, hard visibility test */
    int improved;                       /* 1: the solver's path is returned (strictly
                                           better than the initial path by the guard's
                                           rules below); 0: the initial path is returned */
    int status;                         /* enum nlpplan_status (of the solver's solution) */
    int stages;                         /* solves run: 1 + the continuation's re-solves */
    double sharpness;                   /* the kept stage's sharpness [1/px]: the two
                                           infeasibilities are at it, cost and uncertainty
                                           at nlpplan_input.sharpness */
    /* The never-worse guard (the rules of nlpplan.planner.guard): the solver's path
     * replaces the initial path only when strictly better: valid over invalid, keeping
     * every hard constraint over breaking one, then the lower hard cost. */
    double excess[NLPPLAN_N_GUARD];       /* per group (nlpplan_guard_label): how much the
                                             returned path breaks it (its unit), 0: kept */
    double start_excess[NLPPLAN_N_GUARD]; /* the same of the initial path */
    int invalid;          /* the solver's path is no plan: 1 a rotation that is none (a
                             camera on the interest point), 2 a camera farther than 1e6
                             times the scene's size from the start, 3 not finite; 0: it is */
    int returned_initial; /* 1: the initial path is returned */
    const char *reason;   /* why, in words (static) */
} nlpplan_output;

typedef struct nlpplan_workspace nlpplan_workspace;

/* Allocate the work arrays of every generated function on the heap; NULL on failure. */
nlpplan_workspace *nlpplan_workspace_new(void);
/* Release them (NULL is accepted). */
void nlpplan_workspace_free(nlpplan_workspace *ws);
/* Plan; returns out->status. `out` is filled whenever the status is CONVERGED,
 * NOT_CONVERGED or NONFINITE. */
int nlpplan_plan(const nlpplan_input *in, nlpplan_output *out, nlpplan_workspace *ws);
/* The name of guard group k (0 <= k < NLPPLAN_N_GUARD): "the ellipsoid bound",
 * "hard obstacles[i] (sphere)", "camera.max_turn", "camera.pitch_limits"; "" else. */
const char *nlpplan_guard_label(int k);
/* "converged", "not converged", ... */
const char *nlpplan_status_string(int status);

#ifdef __cplusplus
}
#endif

#endif /* NLPPLAN_PLANNER_H */
