/*
 * Example driver of the nlpplan embedded planner (scene '@NAME@'): reads a scene file
 * (default nlpplan_scene.txt, version 2 to 5; its format is described in its first
 * lines), plans, and
 * prints the path on stdout, one camera per line "x y z", start to goal; the status and
 * the cost, the never-worse guard's reason and every hard constraint the printed path
 * breaks go to stderr. Exit code: 0 converged, 2 not converged, non-finite (the initial
 * path printed) or breaking a hard constraint (path printed), 1 error.
 *
 *   make && ./example [scene.txt]
 */
#include "nlpplan_planner.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* Next whitespace-separated token, '#' comments skipped; 0 at the end of the file. */
static int next_token(FILE *f, char *buf, size_t size) {
    int c;
    size_t n = 0;
    for (;;) {
        c = fgetc(f);
        if (c == EOF) return 0;
        if (c == '#') {
            while (c != '\n' && c != EOF) c = fgetc(f);
            continue;
        }
        if (c != ' ' && c != '\t' && c != '\n' && c != '\r') break;
    }
    while (c != EOF && c != ' ' && c != '\t' && c != '\n' && c != '\r' && c != '#') {
        if (n + 1 < size) buf[n++] = (char)c;
        c = fgetc(f);
    }
    if (c == '#') ungetc(c, f);
    buf[n] = '\0';
    return 1;
}

static int read_numbers(FILE *f, double *v, size_t n) {
    char buf[64], *end;
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!next_token(f, buf, sizeof buf)) return 0;
        v[i] = strtod(buf, &end);
        if (end == buf || *end != '\0') return 0;
    }
    return 1;
}

/* The tail of versions 3 and 4: gamma and the start's and the goal's rotations (row-major)
 * into `rot` (18 numbers); version 2 has none (gamma 0, the look-at rotations). */
static int read_rotations(FILE *f, int version, nlpplan_input *in, double *rot) {
    if (version == 2) return 1;
    if (!read_numbers(f, &in->gamma, 1) || !read_numbers(f, rot, 18)) return 0;
    in->start_rotation = rot;
    in->goal_rotation = rot + 9;
    return 1;
}

/* The rig compiled into this planner: its cameras' lines as the scene file writes them
 * ('k fx fy cx cy width height model distortion... sigma rotation(9) position(3)'), token
 * by token; none without a rig. Its extrinsics and intrinsics are constants of the
 * generated code: a scene's rig section is checked against them, never used. */
#define RIG_CAMERAS @RIG_CAMERAS@
static const char *const rig_tokens[] = {@RIG_TOKENS@};

/* Whether a scene token is the compiled one: the same number (to 1e-12 relative: the
 * file's numbers are written to read back exactly) or the same word. */
static int same_token(const char *a, const char *b) {
    char *ea, *eb;
    double x = strtod(a, &ea), y = strtod(b, &eb), scale;
    if (ea == a || *ea != '\0' || eb == b || *eb != '\0') return strcmp(a, b) == 0;
    scale = fabs(x) > fabs(y) ? fabs(x) : fabs(y);
    return fabs(x - y) <= 1e-12 * (scale > 1 ? scale : 1);
}

/* The end of the scene: nothing without a rig; with one, 'rig M' and the M camera lines,
 * which must be the compiled rig. 0 (with a message) otherwise. */
static int read_rig(FILE *f, const char *name) {
    char buf[64];
    double m;
    size_t i;
    if (!next_token(f, buf, sizeof buf)) {
        if (RIG_CAMERAS == 0) return 1;
        fprintf(stderr, "%s has no rig section: this planner was exported for a rig of %d "
                "cameras (compiled in)\n", name, RIG_CAMERAS);
        return 0;
    }
    if (strcmp(buf, "rig") != 0 || !read_numbers(f, &m, 1)) {
        fprintf(stderr, "%s: not a valid nlpplan scene file ('%s' after the rotations)\n",
                name, buf);
        return 0;
    }
    if (m != (double)RIG_CAMERAS) {
        fprintf(stderr, "%s has a rig of %g cameras; this planner was exported for %d (the rig "
                "is compiled in: export again with nlpplan codegen to change it)\n", name, m,
                RIG_CAMERAS);
        return 0;
    }
    for (i = 0; rig_tokens[i]; ++i) {
        if (!next_token(f, buf, sizeof buf) || !same_token(buf, rig_tokens[i])) {
            fprintf(stderr, "%s: its rig differs from the one compiled into this planner "
                    "(entry %u: '%s', compiled '%s'); the rig is constants of the generated "
                    "code: export again with nlpplan codegen to change it\n", name,
                    (unsigned)i + 1, buf, rig_tokens[i]);
            return 0;
        }
    }
    if (next_token(f, buf, sizeof buf)) {
        fprintf(stderr, "%s: not a valid nlpplan scene file ('%s' after the rig)\n", name, buf);
        return 0;
    }
    return 1;
}

/* Reads the scene into `in`, with points, prior and initial path in `storage` (malloc). */
static int read_scene(const char *name, nlpplan_input *in, double **storage) {
    char tag[64];
    static double rot[18];
    double head[3], scalars[6], bound[2], n_eff, poses[2] = {0, 0};
    double *buf;
    size_t n_points = NLPPLAN_N_POINTS, n_free = NLPPLAN_N_FREE;
    int ok;
    FILE *f = fopen(name, "r");
    if (!f) {
        fprintf(stderr, "cannot open scene file %s\n", name);
        return 0;
    }
    ok = next_token(f, tag, sizeof tag) && strcmp(tag, "nlpplan-scene") == 0 &&
         read_numbers(f, head, 3) && head[0] >= 2 && head[0] <= 5 && head[0] == (int)head[0];
    if (ok && NLPPLAN_LEARNED && head[0] != 5) {
        fprintf(stderr, "%s is a version %g scene file: this planner has the learned "
                "visibility model and needs version 5 (with the points' visibility "
                "parameters)\n", name, head[0]);
        fclose(f);
        return 0;
    }
    if (ok && NLPPLAN_POSE_AWARE && head[0] < 4) {
        fprintf(stderr, "%s is a version %g scene file: this planner estimates the future "
                "poses and needs version 4 (with the pose prior sigmas)\n", name, head[0]);
        fclose(f);
        return 0;
    }
    if (ok && (head[1] != (double)n_points || head[2] != (double)n_free)) {
        fprintf(stderr, "%s has N = %g points and K = %g waypoints; this planner was exported "
                "for N = %d, K = %d\n", name, head[1], head[2], NLPPLAN_N_POINTS, NLPPLAN_N_FREE);
        fclose(f);
        return 0;
    }
    buf = (double *)malloc((17 * n_points + 3 * n_free) * sizeof(double));
    *storage = buf;
    ok = ok && buf && read_numbers(f, buf, 3 * n_points) &&
         read_numbers(f, buf + 3 * n_points, 6 * n_points) &&
         read_numbers(f, buf + 9 * n_points + 3 * n_free, n_points) && read_numbers(f, in->start, 3) &&
         read_numbers(f, in->goal, 3) && read_numbers(f, in->interest, 3) &&
         read_numbers(f, scalars, 6) && read_numbers(f, &n_eff, 1) &&
         /* version 4: the pose prior sigmas (rotation [rad], position [unit]) */
         (head[0] != 4 || read_numbers(f, poses, 2)) &&
         read_numbers(f, bound, 2) && read_numbers(f, buf + 9 * n_points, 3 * n_free) &&
         read_rotations(f, (int)head[0], in, rot) &&
         /* version 5: the learned visibility model's 7 numbers per point and 2 globals */
         (head[0] < 5 || (read_numbers(f, buf + 10 * n_points + 3 * n_free, 7 * n_points) &&
                          read_numbers(f, in->visibility_globals, 2)));
    if (!ok) {
        fclose(f);
        fprintf(stderr, "%s: not a valid nlpplan scene file\n", name);
        return 0;
    }
    ok = read_rig(f, name);
    fclose(f);
    if (!ok) return 0;
    in->points = buf;
    in->prior = buf + 3 * n_points;
    in->initial = buf + 9 * n_points;
    in->weights = buf + 9 * n_points + 3 * n_free;
    in->n_effective = n_eff;
    in->alpha = scalars[0];
    in->beta = scalars[1];
    in->q = scalars[2];
    in->offset = scalars[3];
    in->sharpness = scalars[4];
    in->sigma = scalars[5];
    in->bound_kind = (int)bound[0];
    in->bound = bound[1];
    if (head[0] == 5) in->visibility_params = buf + 10 * n_points + 3 * n_free;
    in->rotation_sigma = poses[0];
    in->position_sigma = poses[1];
    return 1;
}

int main(int argc, char **argv) {
    const char *name = argc > 1 ? argv[1] : "nlpplan_scene.txt";
    nlpplan_input in;
    nlpplan_output out;
    nlpplan_workspace *ws;
    double *storage = NULL;
    int status, j;
    clock_t t0;
    memset(&in, 0, sizeof in);
    if (!read_scene(name, &in, &storage)) {
        free(storage);
        return 1;
    }
    ws = nlpplan_workspace_new();
    t0 = clock();
    status = nlpplan_plan(&in, &out, ws);
    t0 = clock() - t0;
    nlpplan_workspace_free(ws);
    free(storage);
    if (status != NLPPLAN_CONVERGED && status != NLPPLAN_NOT_CONVERGED &&
        status != NLPPLAN_INFEASIBLE && status != NLPPLAN_NONFINITE) {
        fprintf(stderr, "planning failed: %s\n", nlpplan_status_string(status));
        return 1;
    }
    for (j = 0; j < NLPPLAN_N_CAMERAS; ++j)
        printf("%.17g %.17g %.17g\n", out.path[3 * j], out.path[3 * j + 1], out.path[3 * j + 2]);
#if NLPPLAN_N_THETA > 0 || NLPPLAN_TURNING || NLPPLAN_GOAL_GIVEN
    /* with orientation variables, the turning cost or a given goal rotation, then each
     * camera's rotation (row-major, 9 numbers) */
    for (j = 0; j < NLPPLAN_N_CAMERAS; ++j) {
        int a;
        for (a = 0; a < 9; ++a) printf(a < 8 ? "%.17g " : "%.17g\n", out.rotations[9 * j + a]);
    }
#endif
    fprintf(stderr, "%s: C = %.10g (U = %.6g, D = %.6g, Phi = %.6g), bound L = %.6g, "
            "dual/primal infeasibility %.2e/%.2e, %.3f s CPU\n", nlpplan_status_string(status),
            out.cost, out.uncertainty, out.path_cost, out.obstacle_cost, out.bound,
            out.dual_infeasibility, out.primal_infeasibility, (double)t0 / CLOCKS_PER_SEC);
    fprintf(stderr, "hard-visibility C = %.10g (initial path %.10g)%s\n", out.hard_cost,
            out.start_hard_cost, out.improved ? "" : ": the plan did not improve on the "
            "initial path, the initial path is printed");
    fprintf(stderr, "guard: %s\n", out.reason);
    fprintf(stderr, "continuation: %d solve(s), kept sharpness %.17g\n", out.stages,
            out.sharpness);
    for (j = 0; j < NLPPLAN_N_GUARD; ++j)
        if (out.excess[j] > 0)
            fprintf(stderr, "the printed path breaks %s by %.6g%s\n", nlpplan_guard_label(j),
                    out.excess[j], out.start_excess[j] > 0 ? " (the initial path breaks it too)"
                                                           : "");
    return status == NLPPLAN_CONVERGED ? 0 : 2;
}
