/* hello_eval.c -- the smallest libnbtfclient program: connect, list the
 * materials, evaluate a few shading queries on one, evaluate two materials
 * in one request, declare a scene with an accuracy target and evaluate
 * under it in float16 results, and show what an error looks like.
 *
 *   hello_eval http://127.0.0.1:8080 [MATERIAL [SECOND]]
 *
 * The defaults are the two materials a new nbtfd store starts with: "demo"
 * (bricks) and "demo-floor" (cobblestones). */
#include <stdio.h>
#include <stdlib.h>
#include <nbtf/nbtfc.h>

int main(int argc, char **argv) {
    const char *url = argc > 1 ? argv[1] : "http://127.0.0.1:8080";
    const char *mat = argc > 2 ? argv[2] : "demo";
    const char *second = argc > 3 ? argv[3] : "demo-floor";
    nbtfc_conn *c = NULL;
    nbtfc_material_info *list = NULL;
    size_t n = 0;
    int rc;

    /* NULL options: 5 s connect timeout, 300 s per request, 3 retries on 503 */
    if ((rc = nbtfc_connect(url, getenv("NBTF_TOKEN"), NULL, &c)) != NBTFC_OK) {
        fprintf(stderr, "connect %s: %s (%s)\n", url, nbtfc_errstr(rc), nbtfc_errdetail());
        return 1;
    }
    if ((rc = nbtfc_material_list(c, &list, &n)) != NBTFC_OK) goto fail;
    for (size_t i = 0; i < n; i++)
        printf("material %-20s %ux%u tier %s\n", list[i].name, list[i].width, list[i].height, list[i].tier);
    nbtfc_free(list);

    /* queries: u, v, wi.xyz (toward the light), wo.xyz (toward the viewer),
     * unit vectors in the tangent frame (z = surface normal) */
    float q[3 * 8] = {
        0.5f, 0.5f,  0.0f, 0.0f, 1.0f,   0.0f, 0.0f, 1.0f,        /* normal incidence */
        0.25f, 0.75f, 0.6f, 0.0f, 0.8f,  -0.6f, 0.0f, 0.8f,       /* mirror direction */
        0.1f, 0.9f,  0.0f, 0.6f, 0.8f,   0.0f, 0.6f, 0.8f,        /* retro */
    };
    float rgb[3 * 3];
    if ((rc = nbtfc_eval(c, mat, q, 3, rgb, 0)) != NBTFC_OK) goto fail;
    for (int i = 0; i < 3; i++) printf("%s query %d: rgb %.6g %.6g %.6g\n", mat, i, rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);

    /* many materials in one request: query i uses names[index[i]] */
    const char *names[] = { mat, second };
    uint32_t index[3] = { 0, 1, 0 };
    if ((rc = nbtfc_eval_multi(c, names, 2, index, q, 3, rgb, 0)) != NBTFC_OK) goto fail;
    for (int i = 0; i < 3; i++)
        printf("multi query %d (%s): rgb %.6g %.6g %.6g\n", i, names[index[i]], rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);

    /* a scene that states what it needs: the server serves each material
     * with its cheapest variant and precision meeting the target */
    nbtfc_scene_opts so;
    nbtfc_scene_opts_init(&so);
    so.target_db = 20;
    so.max_theta = 60;
    char *status = NULL;
    if ((rc = nbtfc_scene_declare_ex(c, "hello", names, 2, &so, &status)) != NBTFC_OK) goto fail;
    printf("scene hello: %s\n", status);
    nbtfc_free(status);
    nbtfc_eval_opts eo;
    nbtfc_eval_opts_init(&eo);
    eo.scene = "hello";
    eo.flags = NBTFC_EVAL_F16;          /* half the download, ~3 digits */
    if ((rc = nbtfc_eval_ex(c, mat, q, 3, rgb, &eo)) != NBTFC_OK) goto fail;
    printf("scene query 0: rgb %.4g %.4g %.4g\n", rgb[0], rgb[1], rgb[2]);
    if ((rc = nbtfc_scene_delete(c, "hello")) != NBTFC_OK) goto fail;

    /* errors carry the server's code and message */
    rc = nbtfc_eval(c, "no-such-material", q, 3, rgb, 0);
    printf("unknown material: %s [%s], HTTP %d: %s\n", nbtfc_errstr(rc), nbtfc_errname(rc),
           nbtfc_last_http(), nbtfc_errdetail());
    nbtfc_close(c);
    return rc == NBTFC_NOTFOUND ? 0 : 1;
fail:
    fprintf(stderr, "%s [%s]: %s\n", nbtfc_errstr(rc), nbtfc_errname(rc), nbtfc_errdetail());
    nbtfc_close(c);
    return 1;
}
