/* export_html.h -- the example page of `nbtf export --glsl` (export_html.c):
 * head, then a JSON object {"glsl": ..., "textures": {...}}, then tail. */
#ifndef NB_EXPORT_HTML_H
#define NB_EXPORT_HTML_H
extern const char nb_export_html_head[], nb_export_html_tail[];
#endif
