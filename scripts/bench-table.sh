#!/usr/bin/env bash
# Regenerates the table of docs/benchmarks.md: `upres bench --markdown` on the double-drop
# scene at each size (release build; REPEAT runs each, the lowest mean kept, default 2),
# written between the bench:begin and bench:end markers.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

cargo build --release --quiet --bin upres
doc=docs/benchmarks.md
header=""
rows=""
for size in small medium large; do
    out="$(target/release/upres bench --scene double-drop --size "$size" \
        --repeat "${REPEAT:-2}" --markdown -q)"
    table="$(grep '^|' <<<"$out")"
    header="$(head -n 2 <<<"$table")"
    rows+="$(tail -n 1 <<<"$table")"$'\n'
done
table="$header"$'\n'"$rows"
grep -q '^<!-- bench:begin -->$' "$doc" && grep -q '^<!-- bench:end -->$' "$doc" || {
    echo "$doc lacks the bench:begin / bench:end markers" >&2
    exit 1
}
tmp="$(mktemp "$doc.XXXXXX")"
TABLE="$table" awk '
    /^<!-- bench:end -->$/ { printf "%s", ENVIRON["TABLE"]; skip = 0 }
    !skip { print }
    /^<!-- bench:begin -->$/ { skip = 1 }
' "$doc" >"$tmp"
mv "$tmp" "$doc"
printf '%s' "$table"
