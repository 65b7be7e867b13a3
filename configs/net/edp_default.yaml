# EDP uses DQL's actor network.
defaults:
  - dql_default
