"""Static assets of the API (the dashboard page); a package so package-data ships them."""
