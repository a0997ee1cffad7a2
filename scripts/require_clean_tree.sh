# Sourced by the scripts that write results/ (regenerate_results.sh, drive_mix.sh, seed_downstream.sh), from
# the repository root: results must be made from a clean tree, so that each names the commit it was made at.
# Changes under results/ and untracked files do not count; ALLOW_DIRTY=1 overrides.
if [ -n "$(git status --porcelain --untracked-files=no -- . ':(exclude)results')" ] && [ -z "${ALLOW_DIRTY:-}" ]; then
  echo "error: the checkout has uncommitted changes; results must be made from a clean tree (ALLOW_DIRTY=1 overrides)" >&2
  exit 2
fi
