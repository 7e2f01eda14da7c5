"""What is written down: cycle rows and their schemas, MCAP files, session scores."""
