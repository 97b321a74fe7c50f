"""Regenerate docs/results.md (``make results``): see sb3_satgraph.evaluation.results_page.

make results                       # 50 episodes per point (about 2.3 core-hours)
SATGRAPH_EPISODES=10 make results  # fewer episodes, same page
python scripts/make_results.py --only heldout-sat,heldout-search,heldout-track
python scripts/make_results.py --from-saved      # rebuild the page only
"""

from sb3_satgraph.evaluation.results_page import main

if __name__ == "__main__":
    main()
