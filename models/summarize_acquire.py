#!/usr/bin/env python3
"""summarize_acquire.py -- the tables of models/ACQUIRE.md from the records
models/acquire.sh writes: per family, capture (clean / degraded) and variant
(the nbtf acquire options tried), the left-out photo PSNR against the photo
the fit saw the others of, against the clean photo, and the BTF against the
truth at novel pairs (core / grazing views). Records without a degrade field
(older runs, clean 512-px photos) are skipped.
    python3 models/summarize_acquire.py models/acquire.jsonl [PHOTO_RES]
"""
import json
import sys


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else 'models/acquire.jsonl'
    pres = int(sys.argv[2]) if len(sys.argv) > 2 else 256
    rows = {}
    for line in open(path):
        r = json.loads(line)
        if 'degrade' not in r or r['photo_res'] != pres:
            continue
        # the variant names the H-plane mode too when it is not the linear mix
        v = r['variant'] if r['mode'] == 'mix' else '%s-%s' % (r['mode'], r['variant'])
        rows[(r['family'], r['degrade'], v, r['mode'])] = r    # the last run of each wins
    print('| family | capture | variant | left-out photo (dB) | vs clean photo (dB) | BTF core (dB) | BTF grazing (dB) | seconds |')
    print('|---|---|---|---|---|---|---|---|')
    for k in sorted(rows, key=lambda k: (k[0], k[1] != 'none', k[2] != 'default', k[2])):
        r = rows[k]
        c = r['compare']
        print('| %s | %s | %s | %.2f | %.2f | %.2f | %.2f | %.0f |' % (
            k[0], 'clean' if k[1] == 'none' else k[1], k[2], r['loo_psnr_8bit'], r['loo_clean_psnr_8bit'],
            c['core']['psnr'], c['grazing']['psnr'], r['acquire_s']))
    # per variant: the mean change against the degraded default, over the families both have
    base = {k[0]: v for k, v in rows.items() if k[1] != 'none' and k[2] == 'default'}
    clean = {k[0]: v for k, v in rows.items() if k[1] == 'none' and k[2] == 'default'}
    clean_v4 = {k[0]: v for k, v in rows.items() if k[1] == 'none' and k[2] == 'hull-v4'}
    print()
    print('| variant (degraded) | families | d left-out | d vs clean photo | d core | d grazing |')
    print('|---|---|---|---|---|---|')
    variants = sorted({k[2] for k in rows if k[1] != 'none'})
    for v in ['clean capture', 'clean capture, hull-v4'] + variants:
        d = [[], [], [], []]
        for fam, b in base.items():
            if v == 'clean capture':
                r = clean.get(fam)
            elif v == 'clean capture, hull-v4':
                r = clean_v4.get(fam)
            else:
                r = next((x for k, x in rows.items() if k[:3] == (fam, b['degrade'], v)), None)
            if not r:
                continue
            d[0].append(r['loo_psnr_8bit'] - b['loo_psnr_8bit'])
            d[1].append(r['loo_clean_psnr_8bit'] - b['loo_clean_psnr_8bit'])
            d[2].append(r['compare']['core']['psnr'] - b['compare']['core']['psnr'])
            d[3].append(r['compare']['grazing']['psnr'] - b['compare']['grazing']['psnr'])
        if d[0]:
            print('| %s | %d | %+.2f | %+.2f | %+.2f | %+.2f |' % ((v, len(d[0])) + tuple(sum(x) / len(x) for x in d)))


main()
