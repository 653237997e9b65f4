/*
 * Call the exported C planner from your own C program: plan from the current camera to the
 * goal, fly to the first waypoint, plan again from there warm-started with the rest of the
 * previous plan. The structure here is a synthetic grid with an isotropic prior; pass your
 * map's points and their information matrices instead.
 *
 * Built and run by examples/c_planner/run.sh (nlpplan codegen, then this file compiled
 * against the exported nlpplan_planner.h / .c and nlpplan_generated.c).
 */
#include <stdio.h>
#include <string.h>

#include "nlpplan_planner.h"

int main(void) {
    static double points[NLPPLAN_N_POINTS * 3], prior[NLPPLAN_N_POINTS * 6];
    double centroid[3] = {0, 0, 0};
    for (int i = 0; i < NLPPLAN_N_POINTS; ++i) { /* a 2 m x 1 m wall of points at y = 8 */
        double *X = points + 3 * i;
        X[0] = -5.0 + 4.0 * (i % 10) / 9.0;
        X[1] = 8.0 + 0.1 * (i % 3);
        X[2] = -1.0 + 2.0 * (i / 10) / (double)((NLPPLAN_N_POINTS - 1) / 10 + 1);
        for (int k = 0; k < 3; ++k) centroid[k] += X[k] / NLPPLAN_N_POINTS;
        double info[6] = {4.0, 0.0, 0.0, 4.0, 0.0, 1.0}; /* [1/m^2]: 0.5 m, 0.5 m, 1 m */
        memcpy(prior + 6 * i, info, sizeof info);
    }
    nlpplan_input in;
    memset(&in, 0, sizeof in);
    in.points = points;
    in.prior = prior;
    double start[3] = {5.0, 0.0, 0.0}, goal[3] = {-15.0, 0.0, 0.0};
    memcpy(in.start, start, sizeof start);
    memcpy(in.goal, goal, sizeof goal);
    memcpy(in.interest, centroid, sizeof centroid);
    in.alpha = 5e-8;
    in.q = 3.0;
    in.sharpness = 0.1;
    in.sigma = 1.0;
    in.bound_kind = NLPPLAN_BOUND_TIGHT;
    in.rotation_sigma = 0.02;
    in.position_sigma = 0.2;

    nlpplan_workspace *ws = nlpplan_workspace_new();
    if (!ws) return 1;
    nlpplan_output out;
    int status = nlpplan_plan(&in, &out, ws);
    printf("plan 1: status %d, cost %.6g, improved %d\n", status, out.hard_cost, out.improved);
    for (int j = 0; j < NLPPLAN_N_CAMERAS; ++j)
        printf("  %g %g %g\n", out.path[3 * j], out.path[3 * j + 1], out.path[3 * j + 2]);

    /* fly to the first waypoint and plan the same K waypoints from there, warm-started at
       the midpoints of the previous plan's remaining segments */
    double initial[NLPPLAN_N_FREE * 3];
    memcpy(in.start, out.path + 3, sizeof in.start);
    for (int j = 0; j < NLPPLAN_N_FREE; ++j)
        for (int k = 0; k < 3; ++k) {
            double a = out.path[3 * (j + 1) + k], b = out.path[3 * (j + 2) + k];
            initial[3 * j + k] = 0.5 * (a + b);
        }
    in.initial = initial;
    status = nlpplan_plan(&in, &out, ws);
    printf("plan 2 (from the first waypoint): status %d, cost %.6g\n", status, out.hard_cost);
    for (int j = 0; j < NLPPLAN_N_CAMERAS; ++j)
        printf("  %g %g %g\n", out.path[3 * j], out.path[3 * j + 1], out.path[3 * j + 2]);
    nlpplan_workspace_free(ws);
    return status == NLPPLAN_CONVERGED || status == NLPPLAN_NOT_CONVERGED ? 0 : 1;
}
