"""What a person reads besides the terminal: validation heat maps and layers, a render's
output set, and the HTML report page."""
