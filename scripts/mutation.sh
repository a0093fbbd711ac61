#!/usr/bin/env bash
# Mutation testing: do the tests fail when the code is changed? Slow (hours for everything on
# a small machine), so it is not part of .ci/run; see docs/testing.md for the measured rates.
#
#   scripts/mutation.sh rust [K/N]       cargo mutants on rust/core; K/N runs every N-th mutant
#                                        starting at K (round robin: a spread-out sample)
#   scripts/mutation.sh python [GLOB...] mutmut on the Python modules that compute trusted
#                                        numbers ([tool.mutmut] only_mutate); GLOBs pick
#                                        mutants by name, e.g. 'fashionnet.metrics.*'
#   scripts/mutation.sh python-sample N SEED
#                                        mutmut on N mutants drawn from all of them with
#                                        random.seed(SEED); random.sample (docs/testing.md)
#
# Everything runs under `nice -n 19`, mutmut with one child (the machine is shared). Results:
# cargo mutants writes target/mutation/mutants.out/{caught,missed,unviable,timeout}.txt; for
# mutmut run `mutmut results` / `mutmut show NAME` in target/mutmut/.
# Needs `cargo install cargo-mutants` and `pip install -e ".[mutation]"` (mutmut 3).
set -euo pipefail
cd "$(dirname "$0")/.."

what="${1:-}"
shift || true
case "$what" in
rust)
    shard=()
    if [[ $# -gt 0 ]]; then
        shard=(--shard "$1" --sharding round-robin)
    fi
    # --gitignore true: the copy cargo mutants builds in leaves out the ignored .venv and
    # target/ (4.5 MB instead of 1.3 GB with torch in the venv).
    mkdir -p target/mutation
    exec nice -n 19 cargo mutants --package elasticwarp-core --jobs 1 --gitignore true \
        "${shard[@]}" --output target/mutation
    ;;
python | python-sample)
    if [[ "$what" == python-sample && $# -ne 2 ]]; then
        sed -n "2,17p" "$0" >&2
        exit 2
    fi
    # mutmut imports mutated code from ./src only, and the package lives in python/
    # (maturin's python-source): run it in a copy with python/ renamed src/.
    stage=target/mutmut
    rm -rf "$stage"
    mkdir -p "$stage"
    cp -r python "$stage/src"
    cp -r tests pyproject.toml "$stage/"
    find "$stage" -name __pycache__ -prune -exec rm -rf {} +
    cd "$stage"
    if [[ "$what" == python-sample ]]; then
        # Generate the mutants (and mutmut's test statistics) without running any: mutmut
        # then stops on the empty filter, which is the one failure expected here.
        if ! nice -n 19 mutmut run nothing >generate.log 2>&1; then
            grep -q "nothing matches" generate.log || { cat generate.log >&2; exit 1; }
        fi
        mapfile -t names < <(mutmut results --all true | sed -E 's/^ *([^:]+):.*/\1/' |
            python -c 'import random, sys
names = sys.stdin.read().split()
random.seed(int(sys.argv[2]))
print("\n".join(random.sample(names, int(sys.argv[1]))))' "$1" "$2")
        set -- "${names[@]}"
    fi
    nice -n 19 mutmut run --max-children 1 "$@"
    mutmut results | { grep -v ': not checked$' || true; }  # the mutants that ran and survived
    ;;
*)
    sed -n "2,17p" "$0" >&2
    exit 2
    ;;
esac
