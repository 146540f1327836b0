//! Connectivity of the usable-link graph and its algebraic connectivity lambda_2
//! (paper Sec. 2.2.1 and 3; ALGORITHM.md item 3).

use nalgebra::DMatrix;

/// True when the undirected graph on `n` nodes with `edges` is connected (n <= 1 is).
pub fn is_connected(n: usize, edges: impl IntoIterator<Item = (usize, usize)>) -> bool {
    if n <= 1 {
        return true;
    }
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut comps = n;
    for (a, b) in edges {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra] = rb;
            comps -= 1;
        }
    }
    comps == 1
}

/// lambda_2, the second-smallest eigenvalue of the unweighted graph Laplacian L = D - A.
/// It is > 0 exactly when the graph is connected. Returns 0 for n <= 1.
pub fn algebraic_connectivity(n: usize, edges: impl IntoIterator<Item = (usize, usize)>) -> f64 {
    if n <= 1 {
        return 0.0;
    }
    let mut l = DMatrix::<f64>::zeros(n, n);
    for (a, b) in edges {
        if a == b {
            continue;
        }
        l[(a, b)] -= 1.0;
        l[(b, a)] -= 1.0;
        l[(a, a)] += 1.0;
        l[(b, b)] += 1.0;
    }
    let mut ev: Vec<f64> = l.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(f64::total_cmp);
    ev[1].max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_of_three_has_lambda2_one() {
        // Laplacian eigenvalues of P3 are 0, 1, 3.
        let l2 = algebraic_connectivity(3, [(0, 1), (1, 2)]);
        assert!((l2 - 1.0).abs() < 1e-9, "{l2}");
        assert!(is_connected(3, [(0, 1), (1, 2)]));
    }

    #[test]
    fn complete_graph_k4_has_lambda2_four() {
        let e = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
        assert!((algebraic_connectivity(4, e) - 4.0).abs() < 1e-9);
    }

    #[test]
    fn disconnected_graph_has_lambda2_zero() {
        let e = [(0, 1), (2, 3)];
        assert!(!is_connected(4, e));
        assert!(algebraic_connectivity(4, e).abs() < 1e-9);
        assert!(!is_connected(2, []));
    }
}
