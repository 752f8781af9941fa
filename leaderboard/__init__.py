"""The leaderboard harness."""
