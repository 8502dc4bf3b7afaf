print("summary pending")
