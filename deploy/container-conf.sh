#!/bin/sh
# container-conf.sh -- the container's nbtfd.conf: deploy/nbtfd.conf (stdin)
# with the two values a container needs, written to stdout. The image sets
# no NBTFD_* variables: those would override the config file, including a
# Kubernetes ConfigMap mounted over it (the environment wins over --config).
#   sh deploy/container-conf.sh < deploy/nbtfd.conf > /etc/nbtf/nbtfd.conf
exec sed -e 's|^listen[[:space:]].*|listen                     0.0.0.0:8080|' \
         -e 's|^store[[:space:]]*$|store                      /var/lib/nbtf|'
