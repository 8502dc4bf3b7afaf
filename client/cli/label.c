/* label.c -- text on the pictures nbtf writes (compare's contact sheet):
 * a 5 x 7 pixel font of the characters labels use (digits, upper-case
 * letters, a few signs), drawn 1:1 in one colour. No font library: the
 * labels are short and fixed-width, and lower case is drawn as upper case. */
#include <ctype.h>
#include <string.h>
#include "cli.h"

/* rows top to bottom, bit 4 = leftmost pixel */
static const struct { char c; unsigned char row[7]; } glyphs[] = {
    { '0', { 14, 17, 19, 21, 25, 17, 14 } }, { '1', { 4, 12, 4, 4, 4, 4, 14 } },
    { '2', { 14, 17, 1, 2, 4, 8, 31 } },     { '3', { 30, 1, 1, 14, 1, 1, 30 } },
    { '4', { 2, 6, 10, 18, 31, 2, 2 } },     { '5', { 31, 16, 30, 1, 1, 17, 14 } },
    { '6', { 6, 8, 16, 30, 17, 17, 14 } },   { '7', { 31, 1, 2, 4, 8, 8, 8 } },
    { '8', { 14, 17, 17, 14, 17, 17, 14 } }, { '9', { 14, 17, 17, 15, 1, 2, 12 } },
    { 'A', { 14, 17, 17, 31, 17, 17, 17 } }, { 'B', { 30, 17, 17, 30, 17, 17, 30 } },
    { 'C', { 14, 17, 16, 16, 16, 17, 14 } }, { 'D', { 30, 17, 17, 17, 17, 17, 30 } },
    { 'E', { 31, 16, 16, 30, 16, 16, 31 } }, { 'F', { 31, 16, 16, 30, 16, 16, 16 } },
    { 'G', { 14, 17, 16, 23, 17, 17, 15 } }, { 'H', { 17, 17, 17, 31, 17, 17, 17 } },
    { 'I', { 14, 4, 4, 4, 4, 4, 14 } },      { 'K', { 17, 18, 20, 24, 20, 18, 17 } },
    { 'L', { 16, 16, 16, 16, 16, 16, 31 } }, { 'M', { 17, 27, 21, 21, 17, 17, 17 } },
    { 'N', { 17, 25, 21, 19, 17, 17, 17 } }, { 'O', { 14, 17, 17, 17, 17, 17, 14 } },
    { 'P', { 30, 17, 17, 30, 16, 16, 16 } }, { 'R', { 30, 17, 17, 30, 20, 18, 17 } },
    { 'S', { 15, 16, 16, 14, 1, 1, 30 } },   { 'T', { 31, 4, 4, 4, 4, 4, 4 } },
    { 'U', { 17, 17, 17, 17, 17, 17, 14 } }, { 'V', { 17, 17, 17, 17, 17, 10, 4 } },
    { 'W', { 17, 17, 17, 21, 21, 21, 10 } }, { 'X', { 17, 17, 10, 4, 10, 17, 17 } },
    { 'Y', { 17, 17, 10, 4, 4, 4, 4 } },     { '.', { 0, 0, 0, 0, 0, 12, 12 } },
    { '/', { 1, 1, 2, 4, 8, 16, 16 } },      { '-', { 0, 0, 0, 31, 0, 0, 0 } },
    { ':', { 0, 12, 12, 0, 12, 12, 0 } },    { '=', { 0, 0, 31, 0, 31, 0, 0 } },
    { '|', { 4, 4, 4, 4, 4, 4, 4 } },        { '>', { 8, 4, 2, 1, 2, 4, 8 } },
};

void cli_label(nbtf_image *img, int x, int y, const char *text, float v) {
    for (; *text; text++, x += CLI_LABEL_W) {
        char c = (char)toupper((unsigned char)*text);
        const unsigned char *g = NULL;
        for (size_t i = 0; i < sizeof glyphs / sizeof glyphs[0]; i++)
            if (glyphs[i].c == c) { g = glyphs[i].row; break; }
        if (!g) continue;                       /* space, or a character labels do not use */
        for (int r = 0; r < 7; r++)
            for (int b = 0; b < 5; b++) {
                int px = x + b, py = y + r;
                if (!(g[r] >> (4 - b) & 1) || px < 0 || py < 0 || px >= img->w || py >= img->h) continue;
                for (int ch = 0; ch < img->c; ch++) img->px[((size_t)py * img->w + px) * img->c + ch] = v;
            }
    }
}
