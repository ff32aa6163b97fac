"""Process plumbing every command shares: atomic files, exit statuses, argument parsing, CPU settings."""
