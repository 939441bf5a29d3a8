#!/usr/bin/env bash
# Pack one run folder into OUT_DIR/<run>.tar.gz for the trip back from the GPU machine.
#
#   train/pack_run.sh RUN OUT_DIR [MAX_BYTES]
#
# A file over 16 MiB does not come back from that machine. When the whole folder packs larger
# than MAX_BYTES (default 15 MiB; an AMP checkpoint alone holds the discriminator and both
# optimisers, about 12 MB), the tar keeps only the newest checkpoint, which is what --resume and
# hexjax.release read, and says so.
set -euo pipefail
RUN=${1:?usage: train/pack_run.sh RUN OUT_DIR [MAX_BYTES]}
OUT_DIR=${2:?usage: train/pack_run.sh RUN OUT_DIR [MAX_BYTES]}
MAX=${3:-$(( 15 * 1024 * 1024 ))}
DIR=$(dirname "$RUN") NAME=$(basename "$RUN")
TAR="$OUT_DIR/$NAME.tar.gz"
tar czf "$TAR" -C "$DIR" "$NAME"
if [ "$(stat -c %s "$TAR")" -gt "$MAX" ]; then
  NEWEST=$(find "$RUN/checkpoints" -mindepth 1 -maxdepth 1 -name '[0-9]*' -printf '%f\n' \
    | sort -n | tail -1)
  echo "$NAME: packing only checkpoint $NEWEST (all of them pack over $MAX bytes)"
  KEEP="$NAME/checkpoints/$NEWEST"
  (cd "$DIR" && find "$NAME" -path "$NAME/checkpoints/*" ! -path "$KEEP" ! -path "$KEEP/*" \
    -prune -o -print) | tar czf "$TAR" -C "$DIR" --no-recursion -T -
fi
