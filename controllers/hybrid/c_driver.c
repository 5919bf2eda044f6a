/* Driver of the exported explicit law for controllers/hybrid/bench_c.py: reads cases, evaluates, times.
 *
 * in:  int32 n, nv_max, reps; then per case int32 table, int32 partition, double u_prev, double v[nv_max]
 * out: per case int32 status, int32 region, double u0, double cost, double seconds (mean of reps calls,
 *      the first of them without a warm-up)
 * Tables by index: lon/FF, lon/PI, lat/FF, lat/PI, alt/FF, alt/PI.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "explicit_law.h"

static const el_table *const TABLES[6] = {&el_lon_ff, &el_lon_pi, &el_lat_ff, &el_lat_pi, &el_alt_ff, &el_alt_pi};

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    FILE *fi, *fo;
    int32_t hdr[3], n, nv, reps, i, k;
    double v[4096];
    if (argc != 3) {
        fprintf(stderr, "usage: el_driver IN OUT\n");
        return 2;
    }
    for (i = 0; i < 6; i++) /* also reads every byte of the tables once: timed calls meet no first-touch page faults */
        if (el_check(TABLES[i]) != 0) {
            fprintf(stderr, "el_driver: table %s does not read back (byte order, float format or checksum)\n",
                    TABLES[i]->name);
            return 1;
        }
    fi = fopen(argv[1], "rb");
    fo = fopen(argv[2], "wb");
    if (!fi || !fo || fread(hdr, sizeof hdr, 1, fi) != 1) {
        fprintf(stderr, "el_driver: cannot read %s or write %s\n", argv[1], argv[2]);
        return 2;
    }
    n = hdr[0];
    nv = hdr[1];
    reps = hdr[2] > 0 ? hdr[2] : 1;
    if (nv < 1 || nv > 4096) {
        fprintf(stderr, "el_driver: nv_max %d out of range\n", (int)nv);
        return 2;
    }
    for (i = 0; i < n; i++) {
        int32_t tp[2];
        double u_prev, t0, t1;
        el_result r;
        struct {
            int32_t status, region;
            double u0, cost, seconds;
        } rec;
        if (fread(tp, sizeof tp, 1, fi) != 1 || fread(&u_prev, sizeof u_prev, 1, fi) != 1 ||
            fread(v, sizeof(double), (size_t)nv, fi) != (size_t)nv || tp[0] < 0 || tp[0] > 5) {
            fprintf(stderr, "el_driver: case %d unreadable\n", (int)i);
            return 2;
        }
        t0 = now(); /* no warm-up call: each case is timed as the Python bench times it, once in a row */
        for (k = 0; k < reps; k++) el_evaluate(TABLES[tp[0]], v, tp[1], u_prev, &r);
        t1 = now();
        rec.status = r.status;
        rec.region = r.region;
        rec.u0 = r.u0;
        rec.cost = r.cost;
        rec.seconds = (t1 - t0) / reps;
        fwrite(&rec.status, 4, 1, fo);
        fwrite(&rec.region, 4, 1, fo);
        fwrite(&rec.u0, 8, 1, fo);
        fwrite(&rec.cost, 8, 1, fo);
        fwrite(&rec.seconds, 8, 1, fo);
    }
    fclose(fo);
    fclose(fi);
    return 0;
}
