#!/usr/bin/env bash
# Regenerates the tables of docs/benchmarks.md: `upres bench --markdown` on the double-drop
# scene at each size (release build; REPEAT runs each, the lowest mean kept, default 2),
# written between the bench:begin and bench:end markers; then the same with `--surfacing`
# (the level set's cost per frame), between the surfacing:begin and surfacing:end markers;
# then the level-set build's peak memory per output voxel (examples/levelset_bench, small and
# medium), between the levelset:begin and levelset:end markers.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

cargo build --release --quiet --bin upres --example levelset_bench
doc=docs/benchmarks.md

# The table of `upres bench ... --markdown $extra` over the three sizes.
table_of() {
    local header="" rows="" out table
    for size in small medium large; do
        # shellcheck disable=SC2086
        out="$(target/release/upres bench --scene double-drop --size "$size" \
            --repeat "${REPEAT:-2}" --markdown -q $1)"
        table="$(grep '^|' <<<"$out")"
        header="$(head -n 2 <<<"$table")"
        rows+="$(tail -n 1 <<<"$table")"$'\n'
    done
    printf '%s\n%s' "$header" "$rows"
}

# Replaces the lines between <!-- $1:begin --> and <!-- $1:end --> with $2.
replace() {
    grep -q "^<!-- $1:begin -->\$" "$doc" && grep -q "^<!-- $1:end -->\$" "$doc" || {
        echo "$doc lacks the $1:begin / $1:end markers" >&2
        exit 1
    }
    local tmp
    tmp="$(mktemp "$doc.XXXXXX")"
    TABLE="$2" BEGIN="<!-- $1:begin -->" END="<!-- $1:end -->" awk '
        $0 == ENVIRON["END"] { printf "%s\n", ENVIRON["TABLE"]; skip = 0 }
        !skip { print }
        $0 == ENVIRON["BEGIN"] { skip = 1 }
    ' "$doc" >"$tmp"
    mv "$tmp" "$doc"
}

engine="$(table_of "")"
replace bench "$engine"
surfacing="$(table_of --surfacing)"
replace surfacing "$surfacing"
levelset="| size | build | surface points | voxels | seconds | MB above the start | bytes per voxel |
| --- | --- | ---: | ---: | ---: | ---: | ---: |"
# One build per process: memory freed by an earlier build stays resident and hides the next
# build's peak.
for size in small medium; do
    for only in with points; do
        levelset+=$'\n'"$(LS_ONLY=$only LS_MARKDOWN=1 target/release/examples/levelset_bench \
            "$size" 2>/dev/null | grep '^|')"
    done
done
replace levelset "$levelset"
printf '%s\n%s\n%s\n' "$engine" "$surfacing" "$levelset"
