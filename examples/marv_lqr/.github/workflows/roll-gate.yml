# A hosted CI's gate for a repository that holds this plug-in (copy to your repository's
# .github/workflows/): install marv_jax and the plug-in, fly the campaign, gate it on its bounds.
# A failed bound makes `marv check` exit 1, which fails the job; the report is kept as an
# artifact so that a failure can be read without re-running it.
name: roll-autopilot-gate
on: [push, pull_request]
jobs:
  gate:
    runs-on: ubuntu-latest
    timeout-minutes: 60
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: install marv_jax and the plug-in
        run: |
          python -m pip install "marv_jax @ git+https://github.com/OWNER/marv_jax"  # or a release
          python -m pip install -e .
      - name: fly the campaign
        run: marv run campaigns/lqr_quickstart.yaml --out results/lqr_quickstart --quiet
      - name: report
        run: marv report results/lqr_quickstart
      - name: gate
        run: marv check results/lqr_quickstart --bounds campaigns/bounds.yaml
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: lqr-quickstart-report
          path: results/lqr_quickstart/report
