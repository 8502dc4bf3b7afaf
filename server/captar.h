/* captar.h -- the capture-set tar of an acquire job (server/captar.c). */
#ifndef NB_CAPTAR_H
#define NB_CAPTAR_H
#include "nbtfd.h"

/* Unpacks tar into dir (created if needed): regular files and folders
 * only, names inside dir. CORRUPT (damaged archive), INVALID (a link,
 * a name outside dir, no file at all), IOERR. */
int  nb_captar_extract(const char *tar, const char *dir);
/* rm -r dir (the unpacked capture of a finished job) */
void nb_captar_remove(const char *dir);
#endif
