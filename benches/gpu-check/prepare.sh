#!/usr/bin/env bash
# Prepares the GPU check for a machine with a GPU but no Rust toolchain and no network
# (benches/gpu-check/run.sh runs it there): builds the release binary and the GPU test
# executables the check runs, strips their debug information, downloads the Vulkan loader's
# package, and puts all of it in .gpu-check/ (ignored by git), under 48 MiB.
#
# Usage: benches/gpu-check/prepare.sh
# Then send the checkout with .gpu-check/ to the GPU machine and run
# `benches/gpu-check/run.sh OUTPUT_DIR` there.
set -euo pipefail
cd "$(dirname "$0")/../.."
bundle=.gpu-check
rm -rf "$bundle"
mkdir -p "$bundle/bin" "$bundle/debs"

cargo build --release --bin vertiformer
cp target/release/vertiformer "$bundle/bin/"
# The GPU parity tests: cargo names each test executable in its JSON messages.
for t in gpu_forward gpu_planner; do
    exe=$(cargo test --release --no-run --test "$t" --message-format=json 2>/dev/null |
        python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") \
            and m["target"]["name"] == sys.argv[1]:
        print(m["executable"])' "$t")
    [[ -n $exe ]] || { echo "prepare: no executable for test $t" >&2; exit 1; }
    cp "$exe" "$bundle/bin/$t"
done
strip --strip-debug "$bundle"/bin/*

# The Vulkan loader, for a machine whose image lacks it (run.sh unpacks it only then): the
# amd64 package from this machine's archive, with package lists of its own.
lists=$(mktemp -d)
mkdir -p "$lists/partial"
apt_opts=(-qq -oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
apt-get "${apt_opts[@]}" update
(cd "$bundle/debs" && apt-get "${apt_opts[@]}" download libvulkan1)
rm -rf "$lists"

git rev-parse HEAD >"$bundle/commit"
size=$(du -sm "$bundle" | cut -f1)
echo "prepare: $bundle holds ${size} MiB:"
ls -l "$bundle"/bin "$bundle"/debs
if ((size >= 48)); then
    echo "prepare: $bundle is ${size} MiB, over the 48 MiB a GPU machine takes" >&2
    exit 1
fi
